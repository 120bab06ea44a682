# Deployment recipe: a Zenoh router that robots and cameras on other machines connect to.
# The server, simulated robots and cameras join as services when they exist (service issue).
services:
  zenohd:
    image: eclipse/zenoh:1.10.2
    restart: unless-stopped
    ports:
      - "7447:7447"
