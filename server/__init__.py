"""TEDi Stream server: sessions, one batched engine, WebSocket frames (docs/protocol.md)."""
