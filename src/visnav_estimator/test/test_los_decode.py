"""Tests of the compiled line-of-sight decoder (visnav_estimator.los_decode)."""

from __future__ import annotations

import numpy as np
import pytest
from visnav_estimator.los_decode import decode_los
from visnav_msgs_py.errors import LosFormatError
from visnav_msgs_py.los import LosSet, los_from_cdr, los_to_cdr

from visnav_estimator import los_decode


def _outcome(decode, data: bytes, default_sigma: float | None = 2e-3) -> tuple[object, ...]:
    try:
        r = decode(data, default_sigma)
    except LosFormatError as err:
        return ("error", str(err))
    return tuple(
        (x.dtype.str, x.shape, x.tobytes()) if isinstance(x, np.ndarray) else x for x in r
    )


def _random_set(rng: np.random.Generator, n: int, frame: str) -> LosSet:
    v = rng.normal(size=(n, 3))
    v /= np.linalg.norm(v, axis=1)[:, None]
    return LosSet(
        int(rng.integers(0, 10**6)) * 10_000_000 + int(rng.integers(0, 10**6)),
        rng.permutation(np.arange(1, 40, dtype=np.uint32))[:n], v,
        rng.uniform(1e-4, 5e-3, n), rng.normal(size=n), rng.normal(size=n),
        rng.uniform(0, 1, n), rng.uniform(0, 0.01, n), frame,
    )


def test_same_outcome_as_the_general_decoder() -> None:
    # Valid sets, padded, truncated and corrupted bytes, and sets the checks reject.
    rng = np.random.default_rng(41)
    kinds: dict[str, int] = {"decoded": 0, "error": 0}
    for k in range(120):
        los = _random_set(rng, int(rng.integers(1, 12)), "s" * int(rng.integers(1, 20)))
        if k % 6 == 1:
            los.vectors[int(rng.integers(0, len(los.vectors)))] *= 1.0 + 1e-5  # not unit
        elif k % 6 == 2 and len(los.beacon_ids) > 1:
            los.beacon_ids[1] = los.beacon_ids[0]  # duplicate id (encoder keeps it)
        elif k % 6 == 3:
            los.sigma[0] = -1e-3
        elif k % 6 == 4:
            los.t_offset[0] = np.inf
        try:
            data = los_to_cdr(los)
        except LosFormatError:
            continue
        variants = [data, data + b"\0\0\0", data + b"\0\0\0\0", data[:-1], data[:40]]
        for _ in range(12):
            raw = bytearray(data)
            raw[int(rng.integers(0, len(raw)))] = int(rng.integers(0, 256))
            variants.append(bytes(raw))
        for v in variants:
            want = _outcome(los_from_cdr, v)
            assert _outcome(decode_los, v) == want
            kinds["error" if want[0] == "error" else "decoded"] += 1
    assert min(kinds.values()) > 100, kinds


def test_decodes_the_encoders_bytes_exactly() -> None:
    rng = np.random.default_rng(42)
    los = _random_set(rng, 8, "visnav_sensor")
    got = decode_los(los_to_cdr(los), 2e-3)
    want = los_from_cdr(los_to_cdr(los), 2e-3)
    assert _outcome(decode_los, los_to_cdr(los)) == _outcome(los_from_cdr, los_to_cdr(los))
    # The compiled path itself decodes the encoder's bytes (no fallback).
    raw = np.frombuffer(los_to_cdr(los), dtype=np.uint8)
    assert los_decode._parse(raw, los_decode._FIELDS, los_decode._SQ_LO, los_decode._SQ_HI)[0] == 0
    assert got.stamp == want.stamp and got.frame_id == "visnav_sensor"
    assert got.beacon_ids.dtype == want.beacon_ids.dtype
    assert all(a.flags.c_contiguous for a in (got.vectors, got.sigma, got.t_offset))


@pytest.mark.parametrize("default_sigma", [None, -1.0, float("nan"), float("inf")])
def test_default_sigma_is_checked_as_by_the_general_decoder(default_sigma) -> None:
    data = los_to_cdr(_random_set(np.random.default_rng(43), 3, "s"))
    assert _outcome(decode_los, data, default_sigma) == _outcome(los_from_cdr, data,
                                                                 default_sigma)
