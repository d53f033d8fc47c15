"""Which of a real robot's error sources a simulation has: the profiles and the switches.

"realistic" (the default) has them all: the LMS 291's range measurement (lidar.py), the
rotating unit's miscalibration (scanner_calibration.py), line timing with the paper's
synchronised recorder (timing.py; "realistic-host-stamped": the same with a generic
host-stamped recorder instead), wheel
slip, accelerometer tilt and ride jolts (motion.py), surfaces that are not ideal planes
(facades.py, ground.py) and a world that moves (dynamic.py). "ideal" has none of them and
reproduces the earlier simulator's data byte for byte. `without` switches single sources off.
Every source draws from its own seeded stream, so switching one off leaves the others'
numbers as they were.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields, replace

SOURCES = ("range", "calibration", "timing", "motion", "surfaces", "dynamics")
PROFILES = ("realistic", "realistic-host-stamped", "ideal")
HOST_STAMPED = "realistic-host-stamped"  # the realistic profile with timing.py's host-stamped recorder


@dataclass(frozen=True)
class Realism:
    range: object | None = None  # lidar.RangeModelConfig
    calibration: object | None = None  # scanner_calibration.CalibrationConfig
    timing: object | None = None  # timing.TimingConfig
    motion: object | None = None  # motion.MotionConfig
    surfaces: object | None = None  # facades/ground SurfacesConfig
    dynamics: object | None = None  # dynamic.DynamicsConfig

    def enabled(self) -> list[str]:
        return [s for s in SOURCES if getattr(self, s) is not None]

    @property
    def profile(self) -> str:
        on = self.enabled()
        base = HOST_STAMPED if self.timing is not None and getattr(self.timing, "recorder", "") == "host-stamped" \
            else "realistic"
        return "ideal" if not on else base if len(on) == len(SOURCES) else base + " without " + ",".join(
            s for s in SOURCES if s not in on)

    @property
    def scanner_sources(self) -> bool:
        """Whether a scan needs the realistic scan path (else the ideal one, bit for bit)."""
        return any(getattr(self, s) is not None for s in ("range", "calibration", "timing", "dynamics"))

    def to_json(self) -> dict:
        """For the manifest: the profile and every enabled source's parameters."""
        out = {"profile": self.profile}
        for f in fields(self):
            v = getattr(self, f.name)
            if v is not None:
                out[f.name] = {k: (list(x) if isinstance(x, tuple) else x) for k, x in asdict(v).items()}
        return out


def realistic() -> Realism:
    from .dynamic import DynamicsConfig
    from .ground import SurfacesConfig
    from .lidar import RangeModelConfig
    from .motion import MotionConfig
    from .scanner_calibration import CalibrationConfig
    from .timing import TimingConfig

    return Realism(RangeModelConfig(), CalibrationConfig(), TimingConfig(), MotionConfig(), SurfacesConfig(),
                   DynamicsConfig())


def realistic_host_stamped() -> Realism:
    """The realistic profile with a generic host's recorder (timing.py) instead of the paper's synchronised one."""
    from .timing import TimingConfig

    return replace(realistic(), timing=TimingConfig(recorder="host-stamped"))


def ideal() -> Realism:
    return Realism()


def parse_sources(text: str | None, field: str = "--without") -> tuple[str, ...]:
    """'timing,calibration' -> ('timing', 'calibration'); unknown names are a ValueError naming them."""
    if not text:
        return ()
    names = tuple(s.strip() for s in str(text).split(",") if s.strip())
    bad = [s for s in names if s not in SOURCES]
    if bad:
        raise ValueError(f"{field}: unknown source {', '.join(map(repr, bad))} (choose from {', '.join(SOURCES)})")
    return names


def profile(name: str = "realistic", without=()) -> Realism:
    if name not in PROFILES:
        raise ValueError(f"--profile: unknown profile {name!r} (choose one of {', '.join(PROFILES)})")
    without = parse_sources(",".join(without)) if not isinstance(without, str) else parse_sources(without)
    if name == "ideal":
        if without:
            raise ValueError("--without: the ideal profile has no sources to switch off")
        return ideal()
    base = realistic_host_stamped() if name == HOST_STAMPED else realistic()
    return replace(base, **{s: None for s in without})
