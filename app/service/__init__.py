"""The service's wiring: the one composition root (``composition``) and the planner's worker
process (``planner_pool``)."""
