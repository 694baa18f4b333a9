"""BEV features of a clip (re-exports; the code lives in one module per concept).

- :mod:`rad2cli.sim.bev_codec`: the uint8 storage codec (:func:`encode`, :func:`decode`,
  :func:`storage_zero`) and the planar layout (:func:`to_planar`, :func:`to_chw`);
- :mod:`rad2cli.sim.raster`: the semantic raster (:func:`rasterize`, :func:`rasterize_steps`,
  :class:`RasterStyle`);
- :mod:`rad2cli.sim.bev_providers`: the per-clip reference cache (:class:`ReferenceBEV`) and
  the providers (:class:`BEVProvider`, :class:`RasterProvider`, :class:`PrecomputedProvider`,
  :func:`save_precomputed`).
"""

from __future__ import annotations

from rad2cli.sim.bev_codec import (  # noqa: F401
    OCCUPANCY_CHANNELS,
    PLANE,
    VEL_SCALE,
    VEL_ZERO,
    VELOCITY_CHANNELS,
    decode,
    encode,
    is_planar,
    num_planes,
    storage_zero,
    to_chw,
    to_planar,
)
from rad2cli.sim.bev_providers import (  # noqa: F401
    META_FILE,
    BEVProvider,
    PrecomputedProvider,
    RasterProvider,
    ReferenceBEV,
    clip_file,
    save_precomputed,
)
from rad2cli.sim.raster import RasterStyle, rasterize, rasterize_steps  # noqa: F401
