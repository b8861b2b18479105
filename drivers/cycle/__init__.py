"""The cycle thread and what it keeps: the loop (``cycler``), receive dispatch and stop checks
(``monitor``), per-axis live state (``live``), the 0x603F read after an alarm (``diagnosis``),
a stream's bookkeeping (``stream``), controlled stops along the path (``scaling``) and the
real-time helpers (``rt``). The native cycle core (``drivers.native``, ``drivers.cycle.native_cycles``)
is its C counterpart."""
