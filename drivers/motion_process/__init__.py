"""The motion process: the bus, the ``DriveSystem`` and its cycle thread in a spawned child.
``client`` is the service's side (``DriveProcess``), ``server`` what runs in the child."""
