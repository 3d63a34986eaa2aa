"""Files generated from spec.yaml: C for the boards, docs, CAN database.

Regenerate with ``python -m tunnelbot.firmware_protocol.generate``.
"""
