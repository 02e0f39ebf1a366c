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


def test_the_contact_starts_are_the_draws_the_spawn_check_blocks(tmp_path):
    """The same seed's first draws: the share starting in contact is the blocked share of
    blocked_curve (one collision pass), up to trials invalid for another reason."""
    from dualwarp.bench.spawns import blocked_curve

    catalog = TinyCatalog(tmp_path, (("box", 0, "train"), ("box", 1, "train")))
    starts = start_outcomes("pushing", device="cpu", pairs=8, rounds=1, points=64, image_size=48,
                            catalog=catalog)["evaluation"]
    contact, clear = starts["contact"][1], starts["clear"][1]
    (blocked, *_) = blocked_curve("pushing", device="cpu", pairs=8, redraws=0, rounds=1, points=64,
                                  image_size=48, catalog=catalog)
    kept = contact + clear  # of the 8 usable draws at most; the blocked ones among them: blocked * usable
    assert contact <= blocked * 8 + 1e-9 and blocked * kept <= contact + (8 - kept) + 1e-9
    assert kept == 8 and contact == round(blocked * 8) > 0  # these boxes: every trial judged
