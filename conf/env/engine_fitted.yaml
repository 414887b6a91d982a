# The torch backend with its racket law fitted to PyBullet's engine contacts
# (issue 11): eq. (2)'s k_racket by least squares on the outgoing velocities of the
# model-based agents' contacts in PyBullet with `contact: engine`, the ball taken as
# spinless as the torch backend sees it; written by experiments/fit_contact.py
# (results/contact_fit/). Regenerate, don't edit. env=engine_fitted
defaults:
- default
- _self_
ball:
  k_racket:
  - 0.9045
  - 0.9045
  - -0.753
