"""REST routers (/api/v1), authentication dependencies and the one error → HTTP mapping."""
