"""A few procedural objects written as USD assets, behind the catalog's ``assets(task, split)``
interface: the small catalogs the engine-level tests run on."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path


@dataclass
class Entry:
    name: str
    category: str
    path: str
    split: str
    extents: tuple
    mass: float


class TinyCatalog:
    """``objects``: (category slug, seed, evaluation split) per asset, in asset-index order.
    ``title``: entries name their category by its title ("Box") instead of its slug ("box")."""

    def __init__(self, root: Path, objects, *, title: bool = False):
        from dualwarp.scenes.categories import CATEGORIES, generate_object
        from dualwarp.scenes.usd import write_object

        self.entries = []
        for category, seed, split in objects:
            spec = generate_object(category, seed)
            path = write_object(spec, Path(root) / f"{spec.name}.usda")
            label = CATEGORIES[spec.category].title if title else spec.category
            self.entries.append(Entry(spec.name, label, str(path), split, tuple(spec.extents), spec.mass))

    def assets(self, task, split):
        return [e for e in self.entries if e.split == split]
