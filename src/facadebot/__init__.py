"""facadebot: view planning, capture and facade mosaicing for a small ground robot.

Packages and what each may import (README, "Layout"):

- ``errors``, ``messages``: nothing of ours; ``config``: ``errors`` only.
- ``world`` (footprints → local frame, buildings, facade walls): ``config``, ``errors``.
- ``planning`` (goodness, guards, tours, the particle planner): ``world``.
- ``mosaic`` (registration, robust statistics, inpainting): ``config``, ``messages``.
- ``estimation`` (pose EKF, log readers, replay): ``world``, the drivers' pure codecs.
- ``drivers`` (device protocols, transports, mock devices): ``config``, ``messages``.
- ``capture`` (the zenoh capture stream): ``config``, ``messages``.
- ``runtime`` (the onboard daemon): all of the above; ``sim``: ``world``, ``planning``,
  ``drivers``' mocks, ``capture``.
- ``cli``: everything; nothing imports ``cli``.

``world``, ``planning``, ``mosaic`` and ``estimation`` are pure libraries: no asyncio, no
zenoh, no clocks of their own.
"""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("facadebot")
except PackageNotFoundError:  # running from a source tree that was never installed
    __version__ = "0+unknown"

__all__ = ["__version__"]
