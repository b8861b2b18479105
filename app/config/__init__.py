"""The machine file: TOML → validated settings (``settings``) and the one way a validation
error is told to people (``validation``)."""
