"""GPS/INS/encoder localization (Berrabah et al. 2011): GNSS fixes in the local ENU frame and the
integration filter EKF-I as an error-state INS. Pure computation."""
