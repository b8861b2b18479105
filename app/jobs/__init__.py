"""Job state machine and the one job runner shared by the REST service and `moldclean run`."""
