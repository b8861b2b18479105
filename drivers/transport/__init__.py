"""How the cycle thread's frames reach a bus: raw SocketCAN I/O, python-can's virtual bus
without deep copies, and the in-memory wire in front of a simulated bus."""
