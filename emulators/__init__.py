"""The robot's hardware in software: ground truth, device emulators, in-process transports.

Nothing in ``firmware_bridge`` imports this package; the bridge finds it through
the ``firmware_bridge.backends`` entry point (scheme ``emu``).
"""
