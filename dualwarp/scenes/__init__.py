"""dualwarp.scenes: the object assets.

* :mod:`~dualwarp.scenes.categories`: the paper's 15 categories as seeded procedural families
  built from convex parts (:mod:`~dualwarp.scenes.geometry`);
* :mod:`~dualwarp.scenes.usd`: one physics USD file per instance, loaded with Newton's
  ``add_usd`` (:func:`load_object_builder`), and read back (render mesh, collision parts, info);
* :mod:`~dualwarp.scenes.catalog`: the task splits and the default asset set (``scenes/``);
* :mod:`~dualwarp.scenes.importers`: a user's meshes and PartNet-Mobility style folders;
* :mod:`~dualwarp.cli.scenes`: ``dualwarp scenes {build,list,import,show,gallery}``.
"""

from .catalog import SPLITS, AssetEntry, Catalog, build_default
from .categories import CATEGORIES, MATERIALS, MAX_PARTS, ObjectSpec, category_slug, generate_object
from .importers import MeshImportError, import_asset
from .usd import (
    load_object_builder,
    read_asset_info,
    read_collision_parts,
    read_parts,
    read_render_mesh,
    write_object,
)

__all__ = [
    "CATEGORIES",
    "MATERIALS",
    "MAX_PARTS",
    "SPLITS",
    "AssetEntry",
    "Catalog",
    "MeshImportError",
    "ObjectSpec",
    "build_default",
    "category_slug",
    "generate_object",
    "import_asset",
    "load_object_builder",
    "read_asset_info",
    "read_collision_parts",
    "read_parts",
    "read_render_mesh",
    "write_object",
]
