"""Compiled CPU fast paths of the ball physics (numba), in one private place.

:mod:`ttrl.physics._fast.flight` runs :func:`ttrl.physics.predict`'s algorithm and
:mod:`ttrl.physics._fast.bvp` :func:`ttrl.physics.solve_bvp`'s, :mod:`ttrl.physics._fast.spin`
:func:`ttrl.physics.flight.predict_at`'s with spin, per ball in scalar code, with
the maths of :mod:`ttrl.physics.dynamics` and :mod:`ttrl.numerics.hermite` compiled in. They
are taken where :func:`ttrl.numerics.use_fast` allows (CPU, no autograd; off with
``TTRL_REFERENCE=1`` or :func:`ttrl.numerics.reference_path`) and are tested against the
torch reference loops to a tolerance (``tests/physics/test_ball_*_kernel*.py``,
``tests/physics/test_spin.py``).
"""
