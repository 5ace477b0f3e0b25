"""Runtime plumbing shared by the two processes (``station`` and ``vehicle_agent``): the one
function that builds ``zenoh.Config``, the publishers' QoS, and the fixed-rate loop thread.

It sits between ``teleop_core`` (pure; imported here) and the two applications (which import this
and the core, never each other). Nothing here knows about waves or vehicles.
"""
