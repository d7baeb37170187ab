"""The controllers and their blocks: networks (eqs. 37-40), update laws (eqs. 61, 71-78, 124-131),
the velocity observer (eqs. 31-32, 112-117), filters, the stability check (Proposition 4.1) and
the reference trajectories. A controller receives state and never fetches it:
``controller(q_measured, target) -> torques``.
"""
