"""cycles.csv's rows: ``format_row`` gives the bytes ``str`` gives, value for value."""

import math

import numpy as np
import pytest

from cdli_hil.runtime.runlog import format_row


def _reference(row) -> bytes:
    return ",".join(map(str, row)).encode()


def _values(seed: int, n: int) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    bits = rng.integers(0, 2**63, n, dtype=np.uint64) | (rng.integers(0, 2, n, dtype=np.uint64) << np.uint64(63))
    return [
        bits.view(np.float64),  # every exponent, subnormals, NaN payloads
        rng.normal(size=n) * 10.0 ** rng.integers(-25, 25, n),
        np.round(rng.normal(size=n) * 1000, 3) * 10.0 ** rng.integers(-9, 5, n),  # short decimals, as decoded signals
        2.0 ** rng.integers(-1074, 1024, n) * rng.choice([-1, 1], n),  # powers of two: asymmetric rounding intervals
    ]


BOUNDARIES = [1e-4, 1e-5, 1e16, 1e15, 1e-3, 1.0, 5e-324, 2.2250738585072014e-308, 1.7976931348623157e308]


@pytest.mark.parametrize("seed", [0, 1])
def test_rows_as_str_writes_them(seed):
    for values in _values(seed, 50_000):
        floats = values.tolist()
        for i in range(0, len(floats), 97):
            row = [i, *floats[i:i + 97], 3, -7, 0]
            assert format_row(row) == _reference(row)


def test_boundaries_of_repr_notation():
    with np.errstate(over="ignore"):  # past the largest float: an infinity, which falls back to str
        near = [float(np.nextafter(x, toward)) for x in BOUNDARIES for toward in (0.0, math.inf)]
    for v in [*BOUNDARIES, *near, 0.0, -0.0, math.nan, 0.00001234, -0.00009999999999999999, 12.00001, 10.00005]:
        for row in ([v], [1, v], [v, -v, 2.5]):
            assert format_row(row) == _reference(row), row


def test_infinity_and_numpy_scalars_fall_back_to_str():
    for row in ([1.0, math.inf, math.nan], [-math.inf, 0.1], [np.float64(0.1), 2], [np.int64(3), math.nan]):
        assert format_row(row) == _reference(row)
