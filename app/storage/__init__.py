"""What the service keeps on disk: the SQLite database (``database``), the data directory's
layout and permissions (``datadir``) and plan directories (``planfiles``)."""
