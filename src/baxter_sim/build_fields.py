"""Build the distance fields of the URDF's body meshes, and their lower bounds, into the package
(``python -m baxter_sim.build_fields``): run it when the URDF's meshes, :func:`baxter_sim.spherefit.distance_field`
or :func:`~baxter_sim.spherefit.distance_bound` change (the files' keys then change, and a file that is not shipped
is built on first use and cached, a minute each)."""

from __future__ import annotations

import sys
from pathlib import Path

from . import spherefit


def main(argv=None) -> int:
    """``python -m baxter_sim.build_fields``: build the distance fields of the URDF's body meshes and their lower
    bounds afresh into :data:`~baxter_sim.spherefit.SHIPPED_FIELDS` (the package's copy), and remove the files of
    other keys there."""
    import os
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        os.environ["T2A_CACHE"] = tmp  # built fresh: neither the cache nor the shipped copy is read
        from .retarget import Retargeter

        shipped, spherefit.SHIPPED_FIELDS = spherefit.SHIPPED_FIELDS, Path(tmp) / "none"
        try:
            Retargeter()  # its sphere model builds the fields and bounds of every body mesh it pairs with an arm
        finally:
            spherefit.SHIPPED_FIELDS = shipped
        shipped.mkdir(exist_ok=True)
        built = {p.name for pattern in ("distance_field_*.npz", "distance_bound_*.npz") for p in Path(tmp).glob(pattern)}
        for name in sorted(built):
            (Path(tmp) / name).replace(shipped / name)
            print(f"wrote {shipped / name} ({(shipped / name).stat().st_size / 1e6:.2f} MB)")
        for p in [*shipped.glob("distance_field_*.npz"), *shipped.glob("distance_bound_*.npz")]:
            if p.name not in built:
                p.unlink()
                print(f"removed {p} (another key)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
