"""The API's routers, one per resource (DESIGN §5)."""
