"""Software-in-the-loop quadrotor: plant (paper eq. 4/5), sliding-mode controller, faults, telemetry."""
