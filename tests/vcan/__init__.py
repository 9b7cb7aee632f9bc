"""Tests that need a real SocketCAN vcan0 (marker ``vcan``); see docs/vcan.md."""
