"""The REST API and the HTTP server of the rig service."""
