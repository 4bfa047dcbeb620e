"""The zenoh bus: key expressions, message schemas and codec, sessions, credentials."""
