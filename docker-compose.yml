# Deployment recipe: a Zenoh router, the cnr server and simulated agents, each a service, all
# talking through the router (every Zenoh client has an explicit connect endpoint to it).
# Real robots and cameras on other machines connect to the router's port 7447 the same way.
# Tokens: set CNR_OPERATOR_TOKENS / CNR_EXPERIMENTER_TOKENS in the environment or a .env file.
# Zenoh access control: the router enforces deploy/zenohd.json5 (written by `cnr zenoh-acl`);
# `cnr zenoh-acl --out deploy/zenohd.json5 --credentials deploy/secrets` makes the router's
# password file and deploy/secrets/passwords.env: `docker compose --env-file
# deploy/secrets/passwords.env up` (keep deploy/secrets out of version control).
x-cnr-image: &cnr-image
  build: .
  image: cnr:latest
  restart: unless-stopped
  depends_on:
    - zenohd

services:
  zenohd:
    image: eclipse/zenoh:1.10.2
    restart: unless-stopped
    command: ["-c", "/etc/zenoh/router.json5"]
    volumes:
      - ./deploy/zenohd.json5:/etc/zenoh/router.json5:ro
      - ./deploy/secrets/credentials.txt:/etc/zenoh/credentials.txt:ro
    ports:
      - "7447:7447"

  server:
    <<: *cnr-image
    command: ["cnr", "serve", "--host", "0.0.0.0", "--port", "8000", "--data-dir", "/data"]
    environment:
      CNR_ZENOH_MODE: client
      CNR_ZENOH_LISTEN: ""
      CNR_ZENOH_CONNECT: tcp/zenohd:7447
      CNR_ZENOH_USER: server
      CNR_ZENOH_PASSWORD: ${CNR_ZENOH_PASSWORD_SERVER:?run cnr zenoh-acl --credentials}
      CNR_OPERATOR_TOKENS: ${CNR_OPERATOR_TOKENS:?set operator tokens}
      CNR_EXPERIMENTER_TOKENS: ${CNR_EXPERIMENTER_TOKENS:?set experimenter tokens}
    ports:
      - "8000:8000"
    volumes:
      - cnr-data:/data

  cop:
    <<: *cnr-image
    environment:
      CNR_ZENOH_USER: cop1
      CNR_ZENOH_PASSWORD: ${CNR_ZENOH_PASSWORD_COP1:?run cnr zenoh-acl --credentials}
    command: ["cnr", "robot", "--role", "cop", "--id", "cop1", "--map", "mapA",
              "--zenoh-mode", "client", "--connect", "tcp/zenohd:7447"]

  robber:
    <<: *cnr-image
    environment:
      CNR_ZENOH_USER: robber1
      CNR_ZENOH_PASSWORD: ${CNR_ZENOH_PASSWORD_ROBBER1:?run cnr zenoh-acl --credentials}
    command: ["cnr", "robot", "--role", "robber", "--id", "robber1", "--mode", "goal",
              "--map", "mapA", "--zenoh-mode", "client", "--connect", "tcp/zenohd:7447"]

  cameras:
    <<: *cnr-image
    environment:
      CNR_ZENOH_USER: cameras
      CNR_ZENOH_PASSWORD: ${CNR_ZENOH_PASSWORD_CAMERAS:?run cnr zenoh-acl --credentials}
    command: ["cnr", "camera", "--map", "mapA", "--zenoh-mode", "client",
              "--connect", "tcp/zenohd:7447"]

  # ROS 2 robots (robot_agent/README.md, "ROS 2 robots"): zenoh-bridge-ros2dds carries a Nav2
  # robot's DDS topics onto Zenoh keys (/odom -> cop2/odom with --namespace /cop2) and `cnr ros2`
  # maps them to the cnr contract. The bridge usually runs on the robot itself; here it runs
  # on the router's host, on the host network so it sees the DDS traffic of a robot on that
  # LAN. Set ROS_DOMAIN_ID to the robot's. Its Zenoh version matches the router's.
  ros2-bridge:
    image: eclipse/zenoh-bridge-ros2dds:1.10.2
    restart: unless-stopped
    network_mode: host
    environment:
      ROS_DOMAIN_ID: ${ROS_DOMAIN_ID:-0}
    # Authenticates as the ros2-bridge identity of deploy/zenohd.json5 (--cfg sets zenoh
    # config keys; its value is JSON5, hence the quotes).
    command: ["--mode", "client", "--connect", "tcp/127.0.0.1:7447", "--no-multicast-scouting",
              "--cfg", "transport/auth/usrpwd/user:\"ros2bridge\"",
              "--cfg", "transport/auth/usrpwd/password:\"${CNR_ZENOH_PASSWORD_ROS2BRIDGE:?run cnr zenoh-acl --credentials}\"",
              "--namespace", "/cop2",
              "--pub-max-frequency", ".*/camera/image_raw/compressed=2"]
    depends_on:
      - zenohd

  ros2-adapter:
    <<: *cnr-image
    environment:
      CNR_ZENOH_USER: cop2
      CNR_ZENOH_PASSWORD: ${CNR_ZENOH_PASSWORD_COP2:?run cnr zenoh-acl --credentials}
    command: ["cnr", "ros2", "--id", "cop2", "--namespace", "/cop2",
              "--zenoh-mode", "client", "--connect", "tcp/zenohd:7447"]

volumes:
  cnr-data:
