"""Checks on the programs JAX builds (not on their numbers)."""

from __future__ import annotations

import re

# a LAPACK call in StableHLO text: its target, its batch dimensions, the types of its operands
_CALL = re.compile(r"stablehlo\.custom_call @(lapack_\w+)\(.*?num_batch_dims = \"(\d+)\".*?: \((.*?)\) ->")
_TENSOR = re.compile(r"tensor<((?:\d+x)*)f64>")


def batched_lapack_calls(lowered_text: str) -> list[str]:
    """The LAPACK calls of a lowered program (``jax.jit(f).lower(...).as_text()``) whose matrix
    operand carries a batch dimension, as ``"target shape"``.

    jaxlib's CPU LAPACK kernels split a batched call over XLA's intra-op thread pool and wait for
    the pieces; two such calls running at once can wait forever (a hang in
    ``block_until_ready`` with every XLA thread idle), so jaxmorph's programs make none.
    """
    out = []
    for target, batch_dims, operands in _CALL.findall(lowered_text):
        if int(batch_dims) > 0:
            first = _TENSOR.search(operands)
            out.append(f"{target} {first.group(1)[:-1] if first else operands}")
    if lowered_text.count("@lapack_") != len(_CALL.findall(lowered_text)):
        raise ValueError("a LAPACK call without num_batch_dims: the text format changed")
    return out
