"""The drives as the service sees them: the motion process it owns (``motion``) and
commissioning a cell against the machine file (``commission``)."""
