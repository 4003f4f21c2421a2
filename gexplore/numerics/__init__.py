"""The numerical ground floor, with no gexplore import above it: factorisations, solves
and whitening (:mod:`~gexplore.numerics.linalg`), the Kalman filter of actions under a
linear-Gaussian parameter process (:mod:`~gexplore.numerics.kalman`), small optimisers
behind one function each (:mod:`~gexplore.numerics.solvers`) and grouped vmaps
(:mod:`~gexplore.numerics.batching`). Import the modules themselves."""

__all__ = ["batching", "kalman", "linalg", "solvers"]
