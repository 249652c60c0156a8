"""The memoised RDP curves (process and disk) give dp-accounting's epsilons exactly."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from dp_accounting.rdp import rdp_privacy_accountant

from hierfedcea.privacy import accounting, rdp_steps
from hierfedcea.privacy.accounting import RDP_ORDERS, account, dp_event, epsilon
from hierfedcea.privacy.config import TierNoise
from hierfedcea.privacy.ledger import PrivacyLedger

DELTA = 1e-5


@pytest.fixture(autouse=True)
def _fresh(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    """Each test: its own disk cache, empty process caches."""
    monkeypatch.setenv("HIERFEDCEA_CACHE_DIR", str(tmp_path / "cache"))
    rdp_steps.rdp_step.cache_clear()
    rdp_steps._rdp_closed.cache_clear()
    accounting._epsilon.cache_clear()


def _dp_accounting(z: float, segments: list[tuple[float, int]]) -> float:
    """dp-accounting's own RDP accountant on the same event and orders, nothing cached."""
    acc = rdp_privacy_accountant.RdpAccountant(orders=RDP_ORDERS)
    acc.compose(dp_event(z, segments))
    return float(acc.get_epsilon(DELTA))


def test_growing_ledger_with_changing_rate_equals_dp_accounting_exactly() -> None:
    # an on-policy facility: the rate changes every few rounds, 5 steps a round
    rates = [64 / 10040, 64 / 10030, 64 / 10030, 64 / 10020, 64 / 10040, 64 / 10040]
    for z in (0.9, 1.7):
        ledger = PrivacyLedger("sample", TierNoise(("global",), (1.0,), (z,)))
        for server_round, q in enumerate(rates, start=1):
            ledger = ledger.record(q, 5, server_round=server_round)
            segments = list(ledger.segments)
            ours = epsilon(z, segments, delta=DELTA)
            assert ours == _dp_accounting(z, segments)  # to the bit
            spend = account(ledger, delta=DELTA, accountants=("rdp",))
            assert spend.joint.rdp == ours
        assert len(ledger.segments) == 4  # the rate really changed (and came back)


def test_cached_and_uncached_agree_and_keys_are_exact() -> None:
    z = 1.1
    q = 0.0064
    near = math.nextafter(q, 1.0)  # one ulp away: another key, another curve
    a = rdp_steps.rdp_step(q, z)
    b = rdp_steps.rdp_step(near, z)
    c = rdp_steps.rdp_step(q, math.nextafter(z, 2.0))
    np.testing.assert_array_equal(a, rdp_steps.compute_rdp_step(q, z))
    np.testing.assert_array_equal(b, rdp_steps.compute_rdp_step(near, z))
    assert not np.array_equal(a, b)
    assert not np.array_equal(a, c)
    assert len(list(rdp_steps.rdp_cache_dir().glob("*.npz"))) == 3
    assert not a.flags.writeable  # a cached curve cannot be changed by a caller


def test_a_fresh_process_reads_the_disk_entry_bit_for_bit() -> None:
    q, z = 0.0071, 0.8
    first = rdp_steps.rdp_step(q, z).copy()
    rdp_steps.rdp_step.cache_clear()  # as another worker: only the disk cache remains
    again = rdp_steps.rdp_step(q, z)
    np.testing.assert_array_equal(first, again)
    assert rdp_steps.rdp_step.cache_info().misses == 1


def test_a_damaged_entry_still_gives_the_curve() -> None:
    q, z = 0.0052, 1.3
    expected = rdp_steps.compute_rdp_step(q, z)
    rdp_steps.rdp_step(q, z)
    (entry,) = rdp_steps.rdp_cache_dir().glob("*.npz")
    np.savez(entry, rdp=np.zeros(3))  # a wrong shape
    rdp_steps.rdp_step.cache_clear()
    np.testing.assert_array_equal(rdp_steps.rdp_step(q, z), expected)
    for damage in (b"not an npz", entry.read_bytes()[:40], b""):  # junk, a torn write
        entry.write_bytes(damage)
        rdp_steps.rdp_step.cache_clear()
        np.testing.assert_array_equal(rdp_steps.rdp_step(q, z), expected)
    np.savez(entry, other=expected)  # no curve in it
    rdp_steps.rdp_step.cache_clear()
    np.testing.assert_array_equal(rdp_steps.rdp_step(q, z), expected)


def test_closed_segments_are_never_shared_between_multipliers() -> None:
    segments = [(0.0064, 10), (0.0065, 5)]
    for z in (1.0, 1.2, 1.0):
        assert epsilon(z, segments, delta=DELTA) == _dp_accounting(z, segments)
    assert rdp_steps._rdp_closed.cache_info().currsize >= 2


def test_long_ledgers_are_summed_in_the_same_order() -> None:
    rates = (0.006, 0.00601, 0.00602)
    segments = [(rates[i % 3], 1) for i in range(300)]  # 300 segments (no deep recursion)
    curves = {q: rdp_steps.compute_rdp_step(q, 1.0) for q in rates}  # nothing cached
    rdp = np.zeros(len(RDP_ORDERS))
    for q, steps in segments:  # dp-accounting's composition: the same left fold
        rdp = rdp + steps * curves[q]
    reference = rdp_privacy_accountant.compute_epsilon(RDP_ORDERS, rdp, DELTA)[0]
    assert epsilon(1.0, segments, delta=DELTA) == reference
