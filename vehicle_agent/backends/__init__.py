"""Drive backends: the vehicle agent's only contact with motors and sensors."""
