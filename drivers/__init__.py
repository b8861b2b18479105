"""CANopen CiA 402 drive layer: codecs, drive client, cyclic streamer, simulated drives.

Knows integers and cycles only; never imports :mod:`app`.
"""
