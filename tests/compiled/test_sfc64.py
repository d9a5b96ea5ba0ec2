"""``pa_compare.compiled.sfc64``: numpy's own ``Generator(SFC64).standard_normal`` is the oracle.

The draws, the generator's state afterwards and numpy's next draws from it must all be numpy's to the
bit, over enough numbers that the ziggurat's rare tail branch (``|x| > r``) and wedge branches run.
"""

import numpy as np
import pytest
from numba.np.random._constants import ziggurat_nor_r

from pa_compare.compiled.sfc64 import sfc64_standard_normals, sfc64_state


def sfc64_words(generator: np.random.Generator) -> np.ndarray:
    return np.asarray(generator.bit_generator.state["state"]["state"], dtype=np.uint64)


@pytest.mark.parametrize("seed", [0, 1, 12345, 2**63 + 7])
def test_the_compiled_draws_are_numpys_and_move_the_generator_as_numpy_does(seed):
    compiled, reference = (np.random.Generator(np.random.SFC64(seed)) for _ in range(2))
    state = sfc64_state(compiled)
    drawn = []
    for size in (0, 1, 3, 4000, 400_000):
        out = np.empty(size)
        sfc64_standard_normals(state, out)
        np.testing.assert_array_equal(out, reference.standard_normal(size))
        np.testing.assert_array_equal(sfc64_words(compiled), sfc64_words(reference))
        drawn.append(out)
    # The generator object itself has moved on: numpy's next draws from it are the reference's.
    np.testing.assert_array_equal(compiled.standard_normal(100), reference.standard_normal(100))
    assert compiled.bit_generator.state["has_uint32"] == reference.bit_generator.state["has_uint32"]
    everything = np.concatenate(drawn)
    assert np.any(np.abs(everything) > ziggurat_nor_r)  # the tail branch ran


def test_numpy_draws_between_compiled_ones_interleave_on_one_stream():
    compiled, reference = (np.random.Generator(np.random.SFC64(3)) for _ in range(2))
    state = sfc64_state(compiled)
    for size in (7, 1000, 13):
        out = np.empty(size)
        sfc64_standard_normals(state, out)
        np.testing.assert_array_equal(out, reference.standard_normal(size))
        np.testing.assert_array_equal(compiled.standard_normal(size), reference.standard_normal(size))


def test_other_bit_generators_are_refused_naming_the_argument():
    with pytest.raises(TypeError, match="generator: expected an SFC64"):
        sfc64_state(np.random.default_rng(0))  # PCG64
