"""TEDi Stream server (arrives with the server issue)."""
