"""The process that runs on the car: zenoh link, vehicle-side wave port and MJ predictor, speed
servo, limits, watchdog and e-stop latch, and a drive backend (simulator or VESC)."""
