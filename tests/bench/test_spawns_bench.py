"""The spawns bench's --outcomes: first-draw pairs split by how they start, counted per protocol."""

from dualwarp.bench.spawns import start_outcomes
from tests.tiny_catalog import TinyCatalog


def test_start_outcomes_count_every_usable_first_draw_once(tmp_path):
    catalog = TinyCatalog(tmp_path, (("box", 0, "train"), ("box", 1, "train")))
    result = start_outcomes("pushing", device="cpu", pairs=8, rounds=1, points=64, image_size=48,
                            catalog=catalog)
    assert sorted(result) == ["collection", "evaluation"]
    trials = {name: sum(n for _, n in starts.values()) for name, starts in result.items()}
    assert trials["evaluation"] == trials["collection"]  # the same trials, judged twice
    assert 0 < trials["evaluation"] <= 8
    for starts in result.values():
        assert sorted(starts) == ["clear", "contact"]
        assert all(0 <= s <= n for s, n in starts.values())
    assert result["evaluation"]["clear"][1] == result["collection"]["clear"][1]
