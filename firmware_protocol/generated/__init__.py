"""Files generated from spec.yaml: C for the boards, the Python message classes and codecs, docs, CAN database.

``messages.py`` (the classes and enums) and ``codecs.py`` (per-message encode, build and frame
functions, the codec's hot paths) are imported through :mod:`tunnelbot.firmware_protocol.messages`
and :mod:`tunnelbot.firmware_protocol.codec`. Every file here is checked in; the tests fail when
one differs from what the spec gives. Regenerate with ``python -m tunnelbot.firmware_protocol.generate``.
"""
