"""Build the distance fields of the URDF's body meshes into the package (``python -m baxter_sim.build_fields``):
run it when the URDF's meshes or :func:`baxter_sim.spherefit.distance_field` change (the fields' key then
changes, and a field that is not shipped is built on first use and cached, a minute each)."""

from __future__ import annotations

import sys
from pathlib import Path

from . import spherefit


def main(argv=None) -> int:
    """``python -m baxter_sim.build_fields``: build the distance fields of the URDF's body meshes afresh into
    :data:`~baxter_sim.spherefit.SHIPPED_FIELDS` (the package's copy), and remove the fields of other keys there."""
    import os
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        os.environ["T2A_CACHE"] = tmp  # built fresh: neither the cache nor the shipped copy is read
        from .retarget import Retargeter

        shipped, spherefit.SHIPPED_FIELDS = spherefit.SHIPPED_FIELDS, Path(tmp) / "none"
        try:
            Retargeter()  # its IK's sphere model builds the fields of every body mesh it pairs with an arm
        finally:
            spherefit.SHIPPED_FIELDS = shipped
        shipped.mkdir(exist_ok=True)
        built = {p.name for p in Path(tmp).glob("distance_field_*.npz")}
        for name in sorted(built):
            (Path(tmp) / name).replace(shipped / name)
            print(f"wrote {shipped / name} ({(shipped / name).stat().st_size / 1e6:.2f} MB)")
        for p in shipped.glob("distance_field_*.npz"):
            if p.name not in built:
                p.unlink()
                print(f"removed {p} (another key)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
