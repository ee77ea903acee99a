"""Build of the one compiled part: the plausibility judge's usual case (``protocol/_judge.c``).

Everything else is in pyproject.toml. The extension is optional: where it cannot be compiled (no C
compiler), the same judge runs in Python (``protocol.plausible``), slower (docs/plausibility.md "Cost");
tests/unit/protocol/test_protocol_plausible_compiled.py fails when it is missing, so ``make test``
says so. ``-ffp-contract=off``: no fused multiply-add, so each expression rounds as Python's does.
"""

from setuptools import Extension, setup

setup(
    ext_modules=[
        Extension(
            "protocol._judge",
            ["protocol/_judge.c"],
            extra_compile_args=["-O2", "-ffp-contract=off", "-fno-fast-math"],
            optional=True,
        )
    ]
)
