"""The one thing pyproject.toml cannot say in stable form: the C extension.

``tunnelbot.drivers._heartbeat`` is the serial link's native heartbeat thread
(drivers/_heartbeat.c), linked with the boards' generated C encoder, so the heartbeats use
the framing and the spec hash of the spec in the tree at build time. Optional: without a C
compiler the install still works and the link falls back to its Python heartbeat thread
with a warning (tests/test_heartbeat_native.py fails, so CI notices).
"""

from setuptools import Extension, setup

setup(
    ext_modules=[
        Extension(
            "tunnelbot.drivers._heartbeat",
            sources=["drivers/_heartbeat.c", "firmware_protocol/generated/tunnelbot_protocol.c"],
            depends=["firmware_protocol/generated/tunnelbot_protocol.h"],
            include_dirs=["firmware_protocol/generated"],
            extra_compile_args=["-std=gnu11", "-O2", "-Wall"],
            optional=True,
        )
    ]
)
