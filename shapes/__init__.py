"""shapes: photos of a pebble to a DEM clump template (silhouettes, edge fits, ball filling, mass properties)."""
from .massprops import MassProperties, mass_properties
from .template import ClumpTemplate, load_library, load_template

__all__ = ["ClumpTemplate", "load_template", "load_library", "mass_properties", "MassProperties"]
