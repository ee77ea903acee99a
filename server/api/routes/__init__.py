"""HTTP and WebSocket routes of the ground-station API (DESIGN §5), one module per resource."""
