"""ICP localization core (Barczyk et al., IEEE TCST 2015): scan preprocessing, map, point-to-plane
ICP with its covariance, and the invariant / multiplicative EKFs. Pure computation."""
