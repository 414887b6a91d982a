# Sensitivity of the results to the launches' lateral spread (env=narrow_launch; NOT the
# default world, no hardware fact behind it): the first bounce within |y| <= 0.25 m of the
# centre line instead of the default 0.5 m. The paper gives no lateral range (V-A-1); with
# the default spread 22 % of the model-based swings cannot reach the ball in time from rest
# at the joint speed limits, most of them for hits more than 0.4 m off the centre line
# (RESULTS.md, "How many balls can the arm return at all").
#   python experiments/reproduce.py +experiment=table3 env=narrow_launch
defaults:
  - default
  - _self_

launch:
  bounce_y: [-0.25, 0.25]
