"""What runs on (or for) a robot: the Zenoh wire contract and simulated agents."""
