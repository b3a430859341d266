"""The lander as the touchdown rule sees it: legs, pads, belly, tilt tolerance.

The thesis judges a site by one smooth plane under a square footprint. A legged lander
touches the ground with its pads: it settles on the highest ground under each pad, tilts
by the plane through those contacts, can rock onto three of four legs, and a rock under
its body can strike the belly. ``Lander`` holds the geometry that rule needs;
``lunarhda.psafe`` applies it to a DEM.

Geometry (lander frame, metres): ``legs`` pads (3 or 4) evenly spaced on a circle of
radius ``pad_radius_m`` about the lander's vertical axis, pad ``k`` at angle
``orientation + 2 pi k / legs``; each pad is a disc of diameter ``pad_diameter_m``. The
body (belly) is a disc of radius ``body_radius_m`` about the same axis whose underside
sits ``clearance_m`` above the resting plane (the plane through the pad contacts). A
touchdown is safe when the resting plane's tilt is at most ``tilt_tolerance_rad`` and no
terrain under the body rises more than ``clearance_m`` above the resting plane.

What is simplified: the belly is flat and the clearance uniform over the body disc (real
legs and struts slope down towards the pads, so near the pads the true clearance is
lower); pads do not sink; the rule is static (no touchdown dynamics, no friction limit on
slope).
"""
from __future__ import annotations

import math
import os
from dataclasses import asdict, dataclass, fields, replace

from ._validate import in_range, positive, positive_int

__all__ = ["Lander", "LANDER_PRESETS", "get_lander", "lander_for_footprint"]


@dataclass(frozen=True)
class Lander:
    """A legged lander (see the module docstring for the geometry).

    Parameters
    ----------
    legs : int
        Number of legs, 3 or 4.
    pad_radius_m : float, m
        Distance from the lander's axis to each pad centre (> 0).
    pad_diameter_m : float, m
        Diameter of each (disc) footpad (> 0); neighbouring pads may not overlap.
    body_radius_m : float, m
        Radius of the belly disc whose clearance is checked, in (0, pad_radius_m +
        pad_diameter_m / 2].
    clearance_m : float, m
        Height of the belly above the resting plane (> 0): terrain higher than this
        above the plane under the body strikes the lander. At most the lander's width
        (``2 * extent_m``) and at least a thousandth of ``extent_m``: beyond, a length is
        in another unit and the lander is refused.
    tilt_tolerance_rad : float, rad
        Largest safe tilt of the resting plane, in (0, pi/4).
    name : str
        Label carried into results ("custom" unless a preset).
    """

    legs: int
    pad_radius_m: float
    pad_diameter_m: float
    body_radius_m: float
    clearance_m: float
    tilt_tolerance_rad: float
    name: str = "custom"

    def __post_init__(self):
        legs = positive_int("legs", self.legs, 3)
        if legs not in (3, 4):
            raise ValueError(f"legs must be 3 or 4, got {self.legs!r}")
        R = positive("pad_radius_m", self.pad_radius_m)
        d = positive("pad_diameter_m", self.pad_diameter_m)
        spacing = 2.0 * R * math.sin(math.pi / legs)
        if not d < spacing:
            raise ValueError(f"pad_diameter_m must be < {spacing:g} m (the distance between "
                             f"neighbouring pad centres) so that pads do not overlap, got {self.pad_diameter_m!r}")
        in_range("body_radius_m", self.body_radius_m, 0.0, R + 0.5 * d, lo_open=True)
        c = positive("clearance_m", self.clearance_m)
        _check_clearance_scale(c, max(R + 0.5 * d, float(self.body_radius_m)))
        in_range("tilt_tolerance_rad", self.tilt_tolerance_rad, 0.0, math.pi / 4, lo_open=True, hi_open=True)
        if not isinstance(self.name, str) or not self.name:
            raise TypeError(f"name must be a non-empty string, got {self.name!r}")
        for f in ("pad_radius_m", "pad_diameter_m", "body_radius_m", "clearance_m", "tilt_tolerance_rad"):
            object.__setattr__(self, f, float(getattr(self, f)))
        object.__setattr__(self, "legs", legs)

    @property
    def tilt_tolerance_deg(self) -> float:
        return math.degrees(self.tilt_tolerance_rad)

    @property
    def footprint_m(self) -> float:
        """Diameter of the pad-centre circle (the thesis's "lander footprint")."""
        return 2.0 * self.pad_radius_m

    @property
    def extent_m(self) -> float:
        """Radius of everything that touches or overhangs the ground (pads and body)."""
        return max(self.pad_radius_m + 0.5 * self.pad_diameter_m, self.body_radius_m)

    @property
    def symmetry_rad(self) -> float:
        """The lander looks the same after this rotation (2 pi / legs)."""
        return 2.0 * math.pi / self.legs

    def to_record(self) -> dict:
        """JSON-ready fields (tilt also in degrees, for people)."""
        rec = asdict(self)
        rec["tilt_tolerance_deg"] = self.tilt_tolerance_deg
        return rec

    @classmethod
    def from_file(cls, path) -> "Lander":
        """Read a lander from JSON or YAML.

        The file holds one mapping with the field names of this class; the tilt may be
        given as ``tilt_tolerance_deg`` instead of ``tilt_tolerance_rad``, and
        ``preset: NAME`` starts from a preset whose fields the others override::

            {"preset": "thesis", "clearance_m": 0.4}
            legs: 3
            pad_radius_m: 1.2
            pad_diameter_m: 0.3
            body_radius_m: 0.9
            clearance_m: 0.35
            tilt_tolerance_deg: 8
        """
        p = os.fspath(path)
        ext = os.path.splitext(p)[1].lower()
        if ext not in (".json", ".yaml", ".yml"):
            raise ValueError(f"lander file must be .json, .yaml or .yml, got {p!r}")
        try:
            with open(p, encoding="utf-8") as fh:
                text = fh.read()
        except OSError as e:
            raise ValueError(f"cannot read lander file {p!r}: {e.strerror}") from None
        from .io.mappings import DuplicateKeyError, load_mapping_text

        try:
            data = load_mapping_text(text, ext, f"lander file {p!r}")
        except DuplicateKeyError:
            raise
        except ValueError as e:          # json.JSONDecodeError and yaml.YAMLError
            raise ValueError(f"lander file {p!r} is not valid {ext[1:].upper()}: {e}") from None
        except Exception as e:           # yaml.YAMLError does not derive from ValueError
            raise ValueError(f"lander file {p!r} is not valid YAML: {e}") from None
        return cls.from_mapping(data, source=p)

    @classmethod
    def from_mapping(cls, data, source: str = "mapping") -> "Lander":
        """A lander from a dict (the file format of ``from_file``)."""
        if not isinstance(data, dict):
            raise ValueError(f"{source}: a lander must be a mapping of fields, got {type(data).__name__}")
        data = dict(data)
        names = [f.name for f in fields(cls)]
        allowed = names + ["tilt_tolerance_deg", "preset"]
        unknown = sorted(set(data) - set(allowed))
        if unknown:
            raise ValueError(f"{source}: unknown lander field {unknown[0]!r}; allowed: {', '.join(allowed)}")
        if "tilt_tolerance_deg" in data:
            if "tilt_tolerance_rad" in data:
                raise ValueError(f"{source}: give tilt_tolerance_deg or tilt_tolerance_rad, not both")
            deg = data.pop("tilt_tolerance_deg")
            if isinstance(deg, bool) or not isinstance(deg, (int, float)):
                raise TypeError(f"{source}: tilt_tolerance_deg must be a number, got {deg!r}")
            data["tilt_tolerance_rad"] = math.radians(deg)
        base = None
        if "preset" in data:
            name = data.pop("preset")
            if not isinstance(name, str) or name not in LANDER_PRESETS:
                raise ValueError(f"{source}: unknown preset {name!r}; choose one of "
                                 f"{', '.join(sorted(LANDER_PRESETS))}")
            base = LANDER_PRESETS[name]
        missing = [n for n in names if n != "name" and n not in data]
        if base is None and missing:
            raise ValueError(f"{source}: missing lander field {missing[0]!r} (or give 'preset')")
        try:
            if base is not None:
                return replace(base, **{"name": base.name + "+file", **data})
            return cls(**data)
        except (TypeError, ValueError) as e:
            raise type(e)(f"{source}: {e}") from None


def _check_clearance_scale(clearance: float, extent: float):
    """Refuse a belly clearance off by a unit against the lander's own size (issue 26).

    A belly higher than the lander is wide (``2 * extent``, pads and body) or lower than a
    thousandth of its extent belongs to no lander: one of the lengths is in another unit
    (a 30 m clearance on a 2.75 m lander is 30 cm, and makes every boulder harmless).
    """
    from .units import likely_unit

    if clearance > 2.0 * extent:
        raise ValueError(f"clearance_m {clearance:g} m is more than the lander is wide ({2.0 * extent:g} m across "
                         f"pads and body): it reads like {likely_unit(clearance / (0.1 * extent))}; give every "
                         "length in metres")
    if clearance < 1e-3 * extent:
        raise ValueError(f"clearance_m {clearance:g} m is under a thousandth of the lander's {extent:g} m extent "
                         f"(pads and body): the lengths read like {likely_unit(extent / (clearance / 0.1))}; "
                         "give every length in metres")


# Thesis scale (Table 3.1): the "5 m footprint" is the pad-centre circle, four legs at
# 2.5 m with 0.5 m pads, 5 deg slope tolerance. The thesis's 0.3 m roughness tolerance
# bounds the deviation of the ground from the footprint plane anywhere under the
# footprint; under a legged lander the ground under the pads enters through the tilt,
# and the rest of the footprint is where a rock can strike the lander. So the body disc
# reaches to the pads' inner edges (2.5 - 0.25 = 2.25 m) and its clearance is the 0.3 m
# tolerance: a site passes the lander rule where a 0.3 m rock would just touch the belly,
# the same ground and the same height the thesis's roughness check uses.
_THESIS = Lander(legs=4, pad_radius_m=2.5, pad_diameter_m=0.5, body_radius_m=2.25,
                 clearance_m=0.3, tilt_tolerance_rad=math.radians(5.0), name="thesis")

# Chapter 4 (Table 4.1): the quadrotor's 0.2 m footprint, 10 deg and 0.02 m tolerances.
# Four skid feet at 0.1 m, 2 cm across (one cell of the experiment's 0.02 m grid); body
# to the feet's inner edges (0.09 m) with the 0.02 m roughness tolerance as clearance, by
# the same argument as for the thesis lander.
_QUADROTOR = Lander(legs=4, pad_radius_m=0.1, pad_diameter_m=0.02, body_radius_m=0.09,
                    clearance_m=0.02, tilt_tolerance_rad=math.radians(10.0), name="quadrotor")

LANDER_PRESETS: dict[str, Lander] = {"thesis": _THESIS, "quadrotor": _QUADROTOR}
"""Named landers: ``thesis`` (5 m, Table 3.1) and ``quadrotor`` (0.2 m, Table 4.1)."""


def get_lander(spec) -> Lander:
    """A ``Lander`` from a preset name, a ``.json``/``.yaml`` path or a ``Lander``.

    Raises
    ------
    ValueError
        Unknown preset (the message lists the presets), unreadable or invalid file.
    """
    if isinstance(spec, Lander):
        return spec
    if isinstance(spec, os.PathLike):
        return Lander.from_file(spec)
    if not isinstance(spec, str):
        raise TypeError(f"lander must be a Lander, a preset name or a file path, got {type(spec).__name__}")
    if spec in LANDER_PRESETS:
        return LANDER_PRESETS[spec]
    if os.path.splitext(spec)[1].lower() in (".json", ".yaml", ".yml"):
        return Lander.from_file(spec)
    raise ValueError(f"unknown lander {spec!r}; choose a preset ({', '.join(sorted(LANDER_PRESETS))}) "
                     f"or a .json/.yaml file")


def lander_for_footprint(size_m: float, slope_tolerance_rad: float, roughness_tolerance_m: float) -> Lander:
    """The lander the thesis's footprint rule stands for (the pipeline's default lander).

    Four legs on the footprint's circle (``pad_radius_m = size_m / 2``), pads a tenth of
    the footprint across, the body reaching the pads' inner edges, the roughness tolerance
    as clearance and the slope tolerance as tilt tolerance: the construction of the
    ``thesis`` and ``quadrotor`` presets (the comments above), which it returns (by
    name) when the numbers are theirs, so that ``HdaConfig()`` carries ``thesis`` and the
    chapter-4 configuration ``quadrotor``.

    Parameters
    ----------
    size_m : float, m
        Footprint size (``Footprint.size_m``).
    slope_tolerance_rad : float, rad
    roughness_tolerance_m : float, m
    """
    R = 0.5 * positive("size_m", size_m)
    d = 0.2 * R
    lan = Lander(legs=4, pad_radius_m=R, pad_diameter_m=d, body_radius_m=R - 0.5 * d,
                 clearance_m=roughness_tolerance_m, tilt_tolerance_rad=slope_tolerance_rad,
                 name=f"footprint {size_m:g} m")
    for preset in LANDER_PRESETS.values():
        if all(math.isclose(getattr(preset, f), getattr(lan, f), rel_tol=1e-12, abs_tol=1e-15)
               for f in ("pad_radius_m", "pad_diameter_m", "body_radius_m", "clearance_m",
                         "tilt_tolerance_rad")) and preset.legs == lan.legs:
            return preset
    return lan
