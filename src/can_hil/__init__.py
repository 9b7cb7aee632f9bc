"""can-hil: networked, event-triggered, fault-tolerant active suspension HIL emulator."""

__version__ = "0.1.0"
