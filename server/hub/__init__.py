"""The WebSocket fan-out: the wire format, per-client buffers and the hub (DESIGN §5)."""
