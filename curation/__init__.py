"""UltraShape-style data curation: raw 3D assets -> watertight, canonical, filtered training shards.

Layers (imports point down): ``cli -> engine/sink -> stages -> mesh/, filters/ -> schemas/``.
Importing this package does nothing but define the version.
"""

__version__ = "0.1.0"
