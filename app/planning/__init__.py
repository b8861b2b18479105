"""Pure numeric planning core (numpy/scipy only, no I/O).

Pipeline: mold → offset contour → layers → waypoints → path (improved B-spline …) →
time-optimal profile → servo-cycle samples → integer pulses → self-verification.
"""
