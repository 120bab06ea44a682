"""The cnr service: FastAPI app, Zenoh bridge, SQLite event log (see the issues)."""
