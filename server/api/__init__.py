"""The HTTP and WebSocket API (DESIGN §5): authentication and roles, the audit middleware, error
shape, schemas and one route module per resource.
"""
