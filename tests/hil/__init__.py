"""Hardware-in-the-loop tests on real Linux SocketCAN (vcan0); run them through ``scripts/hil``."""
