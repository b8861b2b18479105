"""CANopen and CiA 402 as values: frame codecs, the drive state machine's tables, the expedited
SDO client and bus-load math. No thread of its own, no knowledge of the cycle."""
