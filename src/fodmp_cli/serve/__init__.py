"""Serving a policy over zenoh: the wire format, the policy node and the real-time robot process.

``wire`` has no torch or zenoh dependency (a client needs only numpy); ``zenoh_config`` turns flags and
recipe sections into a ``zenoh.Config``; ``server`` answers plan requests; ``robot`` steps a simulated
env in real time against a server. docs/wire-format.md specifies the messages for other languages.
"""
