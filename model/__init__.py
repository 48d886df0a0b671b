"""Physics and control of the HERO helicopter: models, LQR, kappa(yaw), guidance, units."""
