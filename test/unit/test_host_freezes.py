"""bench/host_freezes.py's arithmetic: where a grid of freezes ends, and which missed cycles fell
at one (the spinners themselves are measured by the bench, not here)."""

from __future__ import annotations

import os
import sys

import pytest

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "..", "bench"))

import host_freezes as hf  # noqa: E402


def probe(ends_s: list[tuple[int, float, float]], start: float = 100.0) -> hf.Probe:
    """A probe that saw freezes (cpu, end time, duration)."""
    return hf.Probe(start, start + 10.0, [(c, e - d, d) for c, e, d in ends_s], cpus=(0, 1))


def test_the_grid_is_where_freezes_end_whatever_their_length():
    # 1.2, 2.2 and 5.2 ms freezes that all end 76.5 ms into a 100 ms slot, and one stray
    p = probe([(0, 100.0765, 0.0012), (1, 100.3765, 0.0022), (0, 101.0765, 0.0052),
               (1, 102.5765, 0.0012), (0, 103.0421, 0.0015)])
    assert p.grid_phase() == pytest.approx(0.0765, abs=1e-6)
    assert len(p.long()) == 5


def test_no_grid_from_too_few_or_scattered_freezes():
    assert probe([(0, 100.0765, 0.0012), (1, 100.1765, 0.0012)]).grid_phase() is None
    scattered = probe([(0, 100.0105, 0.0012), (1, 100.1305, 0.0012), (0, 100.2605, 0.0012),
                       (1, 100.3905, 0.0012)])
    assert scattered.grid_phase() is None
    short = probe([(0, 100.0765 + k * 0.1, 0.0005) for k in range(5)])  # under FREEZE_US
    assert short.grid_phase() is None


def test_a_grid_across_the_slot_boundary_keeps_its_place():
    p = probe([(0, 100.0999, 0.0012), (1, 100.2001, 0.0012), (0, 100.3999, 0.0012)])
    ph = p.grid_phase()
    assert min(ph, hf.GRID_S - ph) < 0.0002


def test_missed_cycles_at_a_slot_are_counted_and_others_not():
    before = probe([(c, 100.0765 + k * 0.1, 0.0012) for k, c in enumerate((0, 1, 0, 1))])
    after = probe([(c, 200.0765 + k * 0.1, 0.0012) for k, c in enumerate((0, 1, 0))], 200.0)
    misses = [(150.0765 - 0.0008, "missed_silent"),  # inside a freeze that ends at the slot
              (150.3765 + 0.0010, "missed_while_late"),  # the tick after a frozen simulator's
              (150.3265, "missed_silent")]  # mid-slot: not at a freeze
    assert hf.at_freezes(misses, before, after) == (2, 3)
    lines = hf.report_lines([("loop", {"misses": misses, "missed": 3, "armed": 10000})],
                            before, after, data=False)
    assert "2 of its 3 missed cycles" in lines[-1] and "success 99.990 %" in lines[-1]


def test_the_grid_drifts_linearly_between_the_probes():
    # 1 ms later at the second probe, 100 s on: half way, half a ms later
    before = probe([(0, 100.0500 + k * 0.1, 0.0012) for k in range(4)])
    after = probe([(0, 200.0510 + k * 0.1, 0.0012) for k in range(4)], 200.0)
    assert hf.grid(before, after)(155.0) == pytest.approx(0.0505, abs=2e-5)
    at_middle = [(155.0505 - 0.0005, "missed_silent")]
    assert hf.at_freezes(at_middle, before, after) == (1, 1)


def test_without_a_grid_nothing_is_attributed():
    empty = probe([])
    assert hf.at_freezes([(1.0, "missed_silent")], empty, empty) is None
    lines = hf.report_lines([("echo", {"misses": [], "missed": 0, "armed": 1})], empty, empty,
                            data=False)
    assert "no freeze grid" in lines[-1]


def test_a_bench_output_is_analysed_again_from_its_data_line(tmp_path, capsys):
    before = probe([(c, 100.0765 + k * 0.1, 0.0012) for k, c in enumerate((0, 1, 0, 1))])
    runs = [("loop", {"misses": [(150.0757, "missed_silent")], "missed": 1, "armed": 100})]
    lines = hf.report_lines(runs, before, before)
    assert lines[-1].startswith(hf.DATA)
    out = tmp_path / "bench.txt"
    out.write_text("other output\n" + "\n".join(lines) + "\n")
    hf.reanalyze(str(out))
    assert capsys.readouterr().out.splitlines() == lines[:-1]
