"""Operator input sources: what the operator commands (longitudinal and steering, each in [-1, 1])
and the force feedback sent back to the hands. ``base`` holds the contract, ``g29`` the Logitech
G29 wheel through Linux evdev."""
