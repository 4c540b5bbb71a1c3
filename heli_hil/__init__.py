"""The host runtime: controllers, the fixed-rate loop, safety, metrics, logging, command line.

Knows loops, control, safety and metrics, never a transport's internals.
"""
