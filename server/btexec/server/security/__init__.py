"""Who may do what: TLS credentials, bearer tokens with roles, and the dev certificate kit.

Nothing here knows the services: the interceptor sees RPC names, the table maps them to roles.
"""
