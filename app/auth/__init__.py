"""Who may do what: bearer tokens and roles (``tokens``), the console's browser sessions with
their CSRF token (``sessions``)."""
