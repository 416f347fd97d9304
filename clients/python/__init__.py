"""TEDi Stream Python client (arrives with the clients issue)."""
