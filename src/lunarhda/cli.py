"""Command line: ``lunarhda demo | scan | designate | stream | montecarlo | experiment | map | descent | warmup``.

The CLI parses arguments and calls the library; defaults come from the configuration
dataclasses. Its contract:

* exit codes: 0 success, 3 no safe site (the answer is "nowhere", which a script must
  be able to tell from success), 1 bad input or runtime error, 2 usage error, 130
  interrupted (Ctrl-C), 143 terminated (SIGTERM, handled as Ctrl-C is: one line, no
  partial output, the finished parts of ``map`` and ``montecarlo`` kept for
  ``--resume``). A closed stdout (``| head``) does not change the code.
* every error is one line on stderr, ``lunarhda: error: ...``, naming the problem and
  the offending value; nothing is written (outputs are staged and swapped in whole);
  ``--debug`` (before or after the subcommand) or ``LUNARHDA_DEBUG=1`` (1/true/yes/on;
  0/false/no/off or unset: off; any other value is refused) shows the traceback
  instead. An unexpected failure says ``internal error`` and points to ``--debug``.
* long computations run in a worker thread so that Ctrl-C stops any command within
  about a second, and print what they are doing with an estimate of how long it takes.
"""
from __future__ import annotations

import argparse
import functools
import json
import math
import os
import sys
import threading
import time
import warnings

from . import __version__

# Only the standard library at import time: the library (numpy, numba, ...) is imported
# inside main(), where Ctrl-C is already handled, so even an interrupt during start-up is
# one line and exit 130.

PROG = "lunarhda"
EXIT_OK, EXIT_ERROR, EXIT_USAGE, EXIT_NO_SAFE_SITE, EXIT_INTERRUPTED = 0, 1, 2, 3, 130
EXIT_TERMINATED = 143     # 128 + SIGTERM, as a shell reports a process the signal ended
#: largest pose coordinate (m): beyond it no planetary map holds the sensor
MAX_POSE_M = 1e7


@functools.lru_cache(maxsize=1)
def _defaults():
    """The configuration dataclasses' defaults: the CLI's one source of default values."""
    from types import SimpleNamespace

    from .footprint import Footprint
    from .hazards import HazardThresholds
    from .lidar import LidarConfig
    from .pipeline import MIN_PSAFE_AUTO, HdaConfig
    from .planes import PlaneFitConfig
    from .psafe import MIN_ORIENTATION_STEP_DEG

    return SimpleNamespace(hda=HdaConfig(), planes=PlaneFitConfig(), footprint=Footprint(), lidar=LidarConfig(),
                           thresholds=HazardThresholds(), min_orientation_step_deg=MIN_ORIENTATION_STEP_DEG,
                           min_psafe_auto=MIN_PSAFE_AUTO)


def _strategy_names() -> tuple[str, ...]:
    from .hazards import STRATEGIES

    return tuple(STRATEGIES)


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, not usage + message
        sys.stderr.write(f"{PROG}: error: {message}\n")
        raise SystemExit(EXIT_USAGE)


class UsageError(ValueError):
    """A combination of options that cannot work together (exit code 2)."""


def _num(kind, lo=None, lo_open=True, hi=None, hi_open=True):
    def parse(text):
        try:
            v = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a {'number' if kind is float else 'whole number'}, "
                                             f"got {text!r}") from None
        if kind is float and not math.isfinite(v):
            raise argparse.ArgumentTypeError(f"must be finite, got {text!r}")
        if lo is not None and (v <= lo if lo_open else v < lo):
            raise argparse.ArgumentTypeError(f"must be {'>' if lo_open else '>='} {lo:g}, got {text!r}")
        if hi is not None and (v >= hi if hi_open else v > hi):
            raise argparse.ArgumentTypeError(f"must be {'<' if hi_open else '<='} {hi:g}, got {text!r}")
        return v
    return parse


def _floats(names: str):
    """argparse type: ``len(names.split(','))`` finite comma-separated numbers."""
    n = len(names.split(","))

    def parse(text):
        try:
            v = tuple(float(t) for t in text.split(","))
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {names}, got {text!r}") from None
        if len(v) != n or not all(math.isfinite(t) for t in v):
            raise argparse.ArgumentTypeError(f"expected {n} finite numbers {names}, got {text!r}")
        return v
    return parse


def _sigma(what: str):
    """argparse type of a declared noise sigma (``--height-sigma``, ``--range-sigma``): in
    [MIN_HEIGHT_SIGMA_M, MAX_HEIGHT_SIGMA_M] m. 0 is refused: a real sensor has noise, and a
    sigma of 0 gives a 0 m rock threshold and P(safe) = 1 (issue 26)."""
    def parse(text):
        from .units import MAX_HEIGHT_SIGMA_M, MIN_HEIGHT_SIGMA_M

        v = _num(float)(text)
        if not MIN_HEIGHT_SIGMA_M <= v <= MAX_HEIGHT_SIGMA_M:
            raise argparse.ArgumentTypeError(
                f"a {what} must be in [{MIN_HEIGHT_SIGMA_M:g}, {MAX_HEIGHT_SIGMA_M:g}] m (a real sensor has noise: "
                f"0 would make every site certain), got {text!r}")
        return v
    return parse


def _check_tolerances(footprint_m: float, roughness_m: float):
    """``--roughness-tol`` against ``--footprint`` (``lunarhda.units``): a usage error."""
    from .units import check_tolerance_scale

    try:
        check_tolerance_scale(footprint_m, roughness_m)
    except ValueError as exc:
        raise UsageError(str(exc)) from None


def _safe_zone(text):
    v = _floats("x0,y0,x1,y1")(text)
    if not (v[2] > v[0] and v[3] > v[1]):
        raise argparse.ArgumentTypeError(f"need x1 > x0 and y1 > y0, got {text!r}")
    return v


def _pose(text):
    v = _floats("x,y,z,roll,pitch,yaw")(text)
    if max(abs(t) for t in v[:3]) > MAX_POSE_M or max(abs(t) for t in v[3:]) > 360.0:
        raise argparse.ArgumentTypeError(f"position within +-{MAX_POSE_M:g} m and angles within +-360 deg "
                                         f"expected, got {text!r}")
    return v


def _min_psafe(text):
    """``auto`` (the documented default), ``none`` (no threshold) or a probability in [0, 1]."""
    t = str(text).strip().lower()
    if t in ("auto", "none"):
        return t
    try:
        float(t)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected auto, none or a probability in [0, 1], got {text!r}") from None
    v = _num(float, 0, lo_open=False, hi=1, hi_open=False)(text)
    return float(v)


def _rock_abundance(text):
    from .unresolved import parse_rock_abundance

    try:
        return parse_rock_abundance(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _margin(text):
    from .margins import parse_margin

    try:
        return parse_margin(text).label
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _margins(text):
    names = tuple(_margin(t) for t in text.split(",") if t.strip())
    if not names or len(set(names)) != len(names):
        raise argparse.ArgumentTypeError(f"expected distinct margins (auto, none or metres), got {text!r}")
    return names


def _strategies(text):
    known = _strategy_names()
    if text == "all":
        return known
    names = tuple(t.strip() for t in text.split(",") if t.strip())
    bad = [n for n in names if n not in known]
    if bad or not names:
        raise argparse.ArgumentTypeError(f"unknown strategy {bad[0] if bad else text!r}; choose from "
                                         f"{', '.join(known)} or 'all'")
    return names


# ------------------------------------------------------------------ running and output

#: True while ``warmup`` runs commands: its own lines stand for their output and progress
_WARMING_UP = False

_EXPLAINED = False      # COMPILING said once in this process; later lines name the kernel

#: how a compilation is announced: what, why, and how to do it once for all
COMPILING = ("compiling numba kernels (the first run after installing or upgrading; later runs "
             "load them from the cache, and `lunarhda warmup` compiles them all at once)")


class _Reporter:
    """Progress lines for long stages, printed by the main thread (see ``_interruptible``).

    While numba compiles a kernel (a cold cache: ``core._jit.CompileWatch`` sees cache
    misses only) the line says so and names the kernel instead of quoting the stage's
    estimate, which the compilation makes wrong.
    """

    def __init__(self, enabled: bool, compiling_only: bool = False):
        self.enabled = enabled and not _WARMING_UP
        self.compiling_only = compiling_only     # no estimates, only what compiles
        self.lock = threading.Lock()
        self.stage = None       # (message, estimate_s, t0, announced)
        self.last_beat = 0.0
        self.compiling = None   # the kernel last announced, and when the compilations started
        self.watch = None
        if self.enabled:
            from .core._jit import compile_watch

            self.watch = compile_watch()

    def __call__(self, message: str, seconds: float | None = None):  # called by the worker
        with self.lock:
            st = self.stage
            if st is not None and st[0].split(" (")[0] == message.split(" (")[0]:
                # the same stage, further on: a new estimate of what is left, no new line
                st[0] = message
                if seconds is not None:
                    st[1] = (time.monotonic() - st[2]) + seconds
                return
            self.stage = [message, seconds, time.monotonic(), False]

    def tick(self):
        if not self.enabled:
            return
        with self.lock:
            st = self.stage
            if st is None:
                return
            msg, est, t0, announced = st
            now = time.monotonic()
            if self._tick_compiling(msg, now, st) or self.compiling_only:
                return
            if not announced and est is not None and est >= 2.0:
                _err_line(f"{msg}: about {_duration(est)} (Ctrl-C stops)")
                st[3] = True
                self.last_beat = now
            elif not announced and now - t0 >= 5.0:
                # longer than its estimate: most often a first run compiling the kernels
                _err_line(f"{msg}: still working after {_duration(now - t0)}")
                st[1] = est          # no invented figure: only a real estimate is repeated
                st[3] = True
                self.last_beat = now
            elif announced and now - self.last_beat >= 15.0:
                # past its estimate, a stage says so instead of repeating a figure it has
                # outrun ("50 s of about 10 s")
                about = ("" if est is None else f" of about {_duration(est)}" if now - t0 <= est
                         else f", longer than the {_duration(est)} estimated")
                _err_line(f"... still {msg.split(' (')[0]}: {_duration(now - t0)}{about}")
                self.last_beat = now


    def _tick_compiling(self, msg, now, st) -> bool:
        """Announce a compilation that has run for 2 s (then each kernel, and every 15 s);
        True while one runs. The stage's estimate starts again when it ends."""
        global _EXPLAINED
        cur = self.watch.current() if self.watch is not None else None
        if cur is None:
            if self.compiling is not None:           # done: the stage's clock excludes it
                st[2] += now - self.compiling[1]
                self.compiling = None
            return False
        name, since = cur
        if now - since < 2.0 and self.compiling is None:
            return True                              # a short one is not worth a line
        stage = msg.split(" (")[0]
        if self.compiling is None or self.compiling[0] != name:
            self.compiling = (name, since if self.compiling is None else self.compiling[1])
            _err_line(f"{stage}: compiling numba kernel {name}" if _EXPLAINED else
                      f"{stage}: {COMPILING}: {name}")
            _EXPLAINED = True
            self.last_beat = now
        elif now - self.last_beat >= 15.0:
            _err_line(f"... still compiling {name}: {_duration(now - since)}")
            self.last_beat = now
        return True


def _duration(s: float) -> str:
    return f"{s:.0f} s" if s < 120 else f"{s / 60:.0f} min"


def _err_line(text: str):
    sys.stderr.write(f"{PROG}: {text}\n")
    sys.stderr.flush()


_WARNINGS: list[str] = []


def _warn(text: str, kind: str = "warning"):
    """A warning: kept until the command succeeds (an error is exactly one line), then
    printed once (the same warning repeated by a library counts once)."""
    text = f"{kind}: " + " ".join(str(text).split())
    if text not in _WARNINGS:
        _WARNINGS.append(text)


def _note(text: str):
    """A note (``lunarhda: note: ...``): an assumption the run made that the input did not
    declare, such as the unit of its heights; kept and printed like a warning."""
    _warn(text, "note")


def _flush_warnings():
    for text in _WARNINGS:
        _err_line(_clip(text))
    _WARNINGS.clear()


def _interruptible(fn, reporter: _Reporter | None = None):
    """Run ``fn()`` in a worker thread; the main thread waits, prints progress, and takes Ctrl-C.

    The kernels release the GIL (numba ``nogil``), so the main thread's signal handler
    runs at once and ``KeyboardInterrupt`` is raised here within a fraction of a second,
    whatever the kernel is doing; the worker is abandoned (a daemon thread) and the
    process exits with 130.
    """
    box = {}

    def work():
        try:
            box["value"] = fn()
        except BaseException as exc:  # re-raised in the main thread
            box["error"] = exc

    t = threading.Thread(target=work, name="lunarhda-work", daemon=True)
    t.start()
    while t.is_alive():
        t.join(0.1)
        if reporter is not None:
            reporter.tick()
    if "error" in box:
        raise box["error"]
    return box["value"]


def _emit(text: str):
    """Print to stdout; a closed pipe (``| head``) or no stdout at all (``>&-``) is not an
    error of ours. Warnings kept so far are printed first, on stderr. While ``warmup``
    runs a command, neither is shown."""
    if _WARMING_UP:
        _WARNINGS.clear()
        return
    _flush_warnings()
    _stdout(text)


def _stdout(text: str):
    if sys.stdout is None:
        return
    try:
        sys.stdout.write(text + "\n")
        sys.stdout.flush()
    except BrokenPipeError:
        _silence_stdout()
    except (OSError, ValueError):  # a closed descriptor
        pass


def _silence_stdout():
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)
    except (OSError, ValueError, AttributeError):  # a replaced sys.stdout (tests) has no fd
        pass


# ------------------------------------------------------------------ SIGTERM

class Terminated(KeyboardInterrupt):
    """SIGTERM, raised in the main thread like Ctrl-C's ``KeyboardInterrupt`` (a subclass):
    every cleanup that runs on Ctrl-C runs (temporary files and stages removed, finished
    parts kept), and the command exits with ``EXIT_TERMINATED``."""


def _on_sigterm(signum, frame):
    import signal

    # once: a second SIGTERM must not break off the cleanup of the first (SIGKILL still can)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    raise Terminated()


def _stopped(exc: KeyboardInterrupt, detail: str = "") -> int:
    """Say that the command was stopped (one line) and return its exit code."""
    if isinstance(exc, Terminated):
        _err_line(f"terminated (SIGTERM){detail}")
        return EXIT_TERMINATED
    _err_line(f"interrupted{detail}")
    return EXIT_INTERRUPTED


# ------------------------------------------------------------------ options

_TRUE = ("1", "true", "yes", "on")
_FALSE = ("", "0", "false", "no", "off")


def _env_flag(name: str) -> bool:
    """An on/off environment variable: 1/true/yes/on or 0/false/no/off (any case; unset or
    empty is off); anything else is refused, naming the variable and its value."""
    raw = os.environ.get(name, "")
    v = raw.strip().lower()
    if v in _TRUE:
        return True
    if v in _FALSE:
        return False
    raise ValueError(f"environment variable {name}={raw!r}: expected 1/true/yes/on or 0/false/no/off")


def _add_common(p):
    # SUPPRESS: a subcommand's own (unset) --debug must not undo the one before the subcommand
    p.add_argument("--debug", action="store_true", default=argparse.SUPPRESS,
                   help="show the traceback of an error")


def _add_hda_options(p, d):
    p.add_argument("--strategy", choices=_strategy_names(), default=d.hda.strategy,
                   help="cost maps to integrate (thesis section 3.3; default %(default)s)")
    p.add_argument("--footprint", type=_num(float, 0), default=d.footprint.size_m, metavar="M",
                   help="lander footprint: square side or disk diameter, m (default %(default)s)")
    from .footprint import SHAPES

    p.add_argument("--footprint-shape", choices=SHAPES, default=d.footprint.shape,
                   help="lander footprint shape (default %(default)s; --method fast needs square)")
    p.add_argument("--slope-tol", type=_num(float, 0, hi=90), default=d.thresholds.slope_deg, metavar="DEG",
                   help="slope tolerance A_THR, degrees (default %(default)s)")
    p.add_argument("--roughness-tol", type=_num(float, 0), default=d.thresholds.roughness_m, metavar="M",
                   help="roughness tolerance R_THR, m (default %(default)s)")
    p.add_argument("--distance-form", choices=("inverse", "linear"), default=d.hda.distance_form,
                   help="DTNR/DTNS cost form (default %(default)s)")
    p.add_argument("--scale", choices=("rousseeuw", "thesis"), default=d.planes.scale,
                   help="LMedS robust scale: Rousseeuw & Leroy, or eq. 9-10 as printed")
    p.add_argument("--method", choices=("auto", "exact", "fast"), default=d.hda.planes.method,
                   help="smooth planes: auto (default: exact up to 2e7 window points in all, i.e. "
                        "cells x window cells, fast above), LMedS on every window point, or the "
                        "full-resolution method (sliding-window least squares, robust refits where "
                        "windows are not one plane)")
    p.add_argument("--fast-robust", choices=("consensus", "window"), default=d.planes.fast.robust,
                   help="with --method fast: robust refits from candidate planes shared by "
                        "16 x 16-cell blocks (default), or subsampled LMedS window by window")
    p.add_argument("--refine-steps", type=_num(int, 1, lo_open=False, hi=100, hi_open=False),
                   default=d.planes.refine_steps, metavar="N",
                   help="inlier selections + refits after LMedS (1 = the thesis; more = concentration "
                        "steps, which settle in a few; at most 100)")
    p.add_argument("--margin", type=_margin, default=d.hda.margin.label, metavar="auto|none|M",
                   help="hazard thresholds derated by what the sampling can miss: auto (from the detection "
                        "model, where no --min-psafe threshold guards the designation; with one, the thesis's "
                        "maps: P(safe) counts what the sampling misses), none (the thesis's maps), or a rock "
                        "margin in metres (default %(default)s)")
    p.add_argument("--max-cells", type=_num(int, 16, lo_open=False), default=d.hda.max_cells, metavar="N",
                   help="refuse grids of more cells, before allocating them (default %(default)s, "
                        "about 7.5 GB)")
    p.add_argument("--seed", type=_num(int, 0, lo_open=False), default=0,
                   help="seed of every random draw (default %(default)s)")
    p.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    p.add_argument("--json", action="store_true", help="print result.json on stdout instead of the summary")


def _add_psafe_options(p, d):
    from .lander import LANDER_PRESETS
    from .pipeline import NOISE_CHOICES

    p.add_argument("--lander", default=None, metavar="PRESET|FILE",
                   help=f"lander of the P(safe) rule: a preset ({', '.join(sorted(LANDER_PRESETS))}) or a "
                        ".json/.yaml file (default: the lander the footprint and tolerances stand for, "
                        "'thesis' for the defaults)")
    p.add_argument("--min-psafe", type=_min_psafe, default="auto", metavar="auto|none|P",
                   help="refuse sites whose P(safe) is below P, whatever the strategy: auto (default) is "
                        f"{d.min_psafe_auto:g} whenever P(safe) is computed; none designates without it")
    p.add_argument("--rock-abundance", type=_rock_abundance, default="auto", metavar="auto|K",
                   help="rocks the grid cannot resolve, in P(safe): auto (default) estimates their abundance "
                        "from the rocks the map detects; K declares a Golombek-Rapp abundance (0: none but "
                        "those the map shows)")
    p.add_argument("--orientation-step", type=_num(float, d.min_orientation_step_deg, lo_open=False, hi=120,
                                                      hi_open=False),
                   default=math.degrees(d.hda.psafe.orientation_step_rad), metavar="DEG",
                   help="lander orientation sweep step, degrees (default %(default)g)")
    p.add_argument("--noise", choices=NOISE_CHOICES, default=d.hda.noise,
                   help="height sigma behind P(safe): the sensor's model, else a declared --height-sigma, "
                        "else estimated from the data (auto); always estimated (empirical); none: no "
                        "P(safe) (default %(default)s)")
    p.add_argument("--height-sigma", type=_sigma("height sigma"), default=d.hda.height_sigma_m,
                   metavar="M", help="declared height sigma of every DEM node or return, m (with --noise auto)")


def _hda_config(a, gsd=None):
    from .footprint import Footprint
    from .hazards import HazardThresholds
    from .margins import parse_margin
    from .pipeline import HdaConfig
    from .planes import FastOptions, PlaneFitConfig

    _check_tolerances(a.footprint, a.roughness_tol)
    return HdaConfig(margin=parse_margin(a.margin),
                     planes=PlaneFitConfig(footprint=Footprint(a.footprint, a.footprint_shape), scale=a.scale,
                                           method=a.method, refine_steps=a.refine_steps,
                                           fast=FastOptions(robust=a.fast_robust)),
                     thresholds=HazardThresholds.from_degrees(a.slope_tol, a.roughness_tol),
                     strategy=a.strategy, distance_form=a.distance_form, gsd_m=gsd, max_cells=a.max_cells,
                     **_psafe_kwargs(a))


def _psafe_kwargs(a) -> dict:
    """HdaConfig fields of the P(safe) options (the lander file is read here: a bad one is exit 1)."""
    import math as _m

    from .psafe import PsafeConfig

    if a.strategy == "psafe" and a.noise == "none":
        raise UsageError("--strategy psafe needs P(safe): drop --noise none")
    if a.min_psafe not in ("auto", "none") and a.noise == "none":
        raise UsageError("--min-psafe needs P(safe): drop --noise none")
    if a.rock_abundance != "auto" and a.noise == "none":
        raise UsageError("--rock-abundance is part of P(safe): drop --noise none")
    if a.height_sigma is not None and a.noise != "auto":
        raise UsageError(f"--height-sigma is used by --noise auto, not --noise {a.noise}")
    from .unresolved import RockModel

    _check_lander_option(a)
    return dict(lander=a.lander, psafe=PsafeConfig(orientation_step_rad=_m.radians(a.orientation_step)),
                noise=a.noise, height_sigma_m=a.height_sigma,
                min_psafe=None if a.min_psafe == "none" else a.min_psafe,
                rock_model=RockModel(abundance=a.rock_abundance))


def _summary(res, extra: str = "") -> str:
    d = res.designation
    lines = [f"strategy   {d.strategy}"]
    if d.ok:
        rec_t = res.to_record()["target"]
        unit = "" if res.dem.crs_unit_m == 1.0 else " (input CRS units)"
        lines += [f"target     x = {_len3(rec_t['x'])}  y = {_len3(rec_t['y'])}  z = {_len3(rec_t['z'])}{unit}  "
                  f"(cell {d.row}, {d.col})",
                  f"cost       {d.cost:.4f}   slope {d.slope_deg:.2f} deg   roughness {d.roughness_m:.3f} m"]
        ts = res.target_safety()
        if ts["p_safe"] is not None:
            # a site the lander does not fit on (pads off the map) has P = 0 and no orientation
            lines.append(f"P(safe)    {ts['p_safe']:.4f}   lander {res.config.lander_model.name}: orientation "
                         f"{_fmt(ts['orientation_deg'], '.0f')} deg, tilt {_fmt(ts['tilt_deg'], '.2f')} deg, "
                         f"belly clearance {_len3(ts['clearance_m'])} m, height sigma {_len3(ts['height_sigma_m'])} m")
            f = ts.get("p_safe_factors")
            if f:
                lines.append(f"factors    geometry {_fmt(f['p_geometry'], '.4f')} (lander {_fmt(f['p_lander'], '.4f')}, "
                             f"footprint rule {_fmt(f['p_footprint'], '.4f')}) x unresolved rocks "
                             f"{_fmt(f['p_unresolved'], '.4f')}")
        else:
            lines.append(f"P(safe)    not computed ({res.noise})")
    else:
        lines.append(f"status     NO SAFE SITE: {d.reason or 'every cell is a hazard, unknown, or too close to the map edge'}")
    if res.assessment is not None:
        u = res.assessment.unresolved
        if math.isfinite(u.k_mean):
            abundance = (f"{'declared' if u.model.declared else 'estimated'} abundance k = {u.k_mean:.3g}"
                         + ("" if u.model.declared else f" (90 % {u.k_low:.2g}-{u.k_high:.2g}, "
                                                       f"{u.n_detections} detections, {u.n_false} false alarms)"))
        else:   # no ground off the slants and unknown cells to count rocks on
            abundance = "abundance not estimated (no ground to count rocks on)"
        lines.append(f"rocks      below the grid: {abundance}"
                     + f"; rocks from {_fmt(u.hazard_height_m, '.2f')} m tall break the lander, planted rocks "
                     + "detected reliably (90 %, median site) from "
                     + ("-" if not math.isfinite(u.detect_height_m) else f"{u.detect_height_m:.2f} m"))
    w = d.weights
    lines.append(f"weights    terrain {w['terrain']:.3f}  dtnr {w['dtnr']:.3f}  dtns {w['dtns']:.3f}")
    lines.append("grid       %d x %d at %.3f m" % (res.dem.shape[0], res.dem.shape[1], res.dem.cell_size_m))
    if res.detection is not None:
        lines.append(f"detection  {res.detection.describe()}")
    if res.maps.margins is None and res.config.margin.mode == "auto" and res.config.min_psafe_value is not None:
        lines.append(f"margins    auto: the thesis's thresholds (P(safe) >= {res.config.min_psafe_value:g} guards "
                     f"the designation, and its rock factor detects down to the noise floor)")
    if res.maps.margins is not None:
        mm = res.maps.margins.to_record()
        lines.append(f"margins    {res.config.margin.label}: rock threshold {_range(mm['rock_threshold_m'], '{:.3f}')} m, "
                     f"slope threshold {_range(mm['slope_threshold_deg'], '{:.2f}')} deg, "
                     f"{mm['n_unsupported_cells']} cells without support")
    lines.append("time [ms]  " + "  ".join(f"{k} {v:.1f}" for k, v in res.timings_ms.items())
                 + "   (one cold run: includes JIT compilation or cache loading; see benchmarks/)")
    return "\n".join(lines) + extra


def _range(stats, fmt) -> str:
    if stats is None:
        return "-"
    lo, hi = fmt.format(stats["min"]), fmt.format(stats["max"])
    return lo if lo == hi else f"{lo}..{hi} (median {fmt.format(stats['median'])})"


def _fmt(v, spec: str) -> str:
    return "-" if v is None or (isinstance(v, float) and not math.isfinite(v)) else format(v, spec)


def _f3(v) -> str:
    return _fmt(v, ".3f")


def _len3(v) -> str:
    """A length in m to 3 decimals, or 2 significant digits below a millimetre (a Kinect's
    0.0004 m height sigma is not "0.000"); never "-0.000"."""
    if v is None or not math.isfinite(float(v)):
        return _fmt(v, ".3f")
    v = float(v)
    t = f"{v:.2g}" if 0.0 < abs(v) < 5e-4 else f"{v:.3f}"
    return t[1:] if t.startswith("-") and float(t) == 0.0 else t


def _status_code(res) -> int:
    return EXIT_OK if res.designation.ok else EXIT_NO_SAFE_SITE


# ------------------------------------------------------------------ commands

def _demo_work(sc, lidar, cfg, seed):
    """The demo's computation on scenario ``sc`` (``lunarhda warmup`` runs it on a small one)."""
    import numpy as np

    from .pipeline import simulate_single_shot
    from .truth import lander_truth, touchdown_truth

    scan_, res = simulate_single_shot(sc.dem, lidar, cfg, rng=seed + 1)
    comparison = []
    zone = sc.safe_zone
    for name in _strategy_names():
        if name == "psafe" and res.safety is None:
            continue                     # --noise none: no P(safe) to rank by
        r = res if name == res.config.strategy else res.restrategise(name)
        d = r.designation
        row = {"strategy": name, "status": d.status, "p_safe": d.p_safe}
        if d.ok:
            tt = touchdown_truth(sc.dem, d.x_m, d.y_m, cfg.footprint, cfg.thresholds)
            cx, cy = zone.center_m
            row.update(x=d.x_m, y=d.y_m, cost=d.cost, inside_safe_zone=bool(zone.contains(d.x_m, d.y_m)),
                       distance_to_safe_zone_centre_m=float(np.hypot(d.x_m - cx, d.y_m - cy)),
                       true_slope_deg=tt.slope_deg, true_max_deviation_m=tt.max_deviation_m,
                       true_safe=tt.safe)
            if res.safety is not None:
                o = r.target_safety()["orientation_deg"]
                lt = lander_truth(sc.dem, d.x_m, d.y_m, cfg.lander_model, cfg.psafe,
                                  None if o is None else math.radians(o))
                row.update(lander_true_safe=lt.safe, lander_true_tilt_deg=lt.tilt_deg,
                           lander_true_clearance_m=lt.clearance_m)
        comparison.append(row)
    # what --rock-abundance auto would say of a declared rock model (the summary prints it)
    auto = res.with_rock_model("auto") if res.assessment is not None and res.config.rock_model.declared else None
    return scan_, res, comparison, auto


def cmd_demo(a) -> int:
    import numpy as np

    from .io import OutputDir
    from .lidar import LidarConfig
    from .outputs import write_outputs
    from .terrain import table31_scenario

    cfg = _hda_config(a)
    OutputDir(a.out)  # check --out before the work
    lidar = LidarConfig()
    t0 = time.perf_counter()
    reporter = _Reporter(enabled=True, compiling_only=True)   # the demo is seconds, once compiled

    def work():
        reporter("demo")
        sc = table31_scenario(a.seed)
        return (sc, *_demo_work(sc, lidar, cfg, a.seed))

    sc, scan_, res, comparison, auto = _interruptible(work, reporter)
    zone = sc.safe_zone
    record = res.to_record()
    mine = next(c for c in comparison if c["strategy"] == res.config.strategy)
    record["scenario"] = {"name": sc.name, "seed": a.seed, "description": sc.description,
                          "safe_zone": list(zone.as_tuple()), "safe_zone_centre": list(zone.center_m),
                          "inside_safe_zone": mine.get("inside_safe_zone", False),
                          "true_safe": mine.get("true_safe", False), **sc.params}
    record["lidar"] = {"altitude_m": lidar.altitude_m, "fov_deg": float(np.rad2deg(lidar.fov_rad)),
                       "samples": lidar.samples, "range_sigma_m": lidar.range_sigma_m,
                       "angle_sigma_deg": float(np.rad2deg(lidar.angle_sigma_rad)),
                       "gsd_m": lidar.gsd_m, "rays_missed": scan_.n_missed}
    record["strategies"] = comparison
    files, record = write_outputs(res, a.out, figures=not a.no_figures, command="demo", record=record,
                                  safe_zone=zone, reference=sc.dem, points=scan_.points,
                                  extra={"reference_dem.tif": sc.dem, "points.npy": scan_.points})
    for w in record["warnings"]:
        _warn(w)
    if a.json:
        _emit(json.dumps(record, indent=2))
        return _status_code(res)
    lines = [f"lunarhda demo: thesis Table 3.1 scenario (seed {a.seed}), {time.perf_counter() - t0:.1f} s",
             _summary(res),
             f"safe zone  x {zone.x_min:g}..{zone.x_max:g}  y {zone.y_min:g}..{zone.y_max:g}: target "
             + ("INSIDE" if record["scenario"]["inside_safe_zone"] else "OUTSIDE")
             + f", true touchdown {'SAFE' if record['scenario']['true_safe'] else 'UNSAFE'}",
             "all strategies:"]
    for c in comparison:
        if c["status"] == "ok":
            lander = ("" if "lander_true_safe" not in c else
                      f"  P(safe) {c['p_safe']:.3f}, lander truth {'safe' if c['lander_true_safe'] else 'UNSAFE'}")
            lines.append(f"  {c['strategy']:<13} ({c['x']:6.1f}, {c['y']:6.1f})  "
                         f"{'inside ' if c['inside_safe_zone'] else 'outside'}  "
                         f"{c['distance_to_safe_zone_centre_m']:5.1f} m from centre  "
                         f"true {'safe' if c['true_safe'] else 'UNSAFE'}{lander}")
        else:
            lines.append(f"  {c['strategy']:<13} no safe site")
    if auto is not None:
        ad = auto.designation
        u = auto.assessment.unresolved
        lines.append(f"rock model declared k = {res.config.rock_model.abundance:g}: this simulated scenario's boulders "
                     "are all above the detection limit, its cobbles under the tolerance")
        lines.append("  estimated from the map instead (--rock-abundance auto, what a scan of unknown ground gets): "
                     f"k = {u.k_mean:.3g} from {u.n_detections} detections; "
                     + (f"target P(safe) {auto.target_safety()['p_safe']:.3f}" if ad.ok else
                        f"no safe site ({ad.reason})"))
    lines.append(f"wrote {len(files)} files to {os.path.abspath(a.out)}")
    _emit("\n".join(lines))
    return _status_code(res)


def cmd_scan(a) -> int:
    import numpy as np

    from .io import InputError, read_dem, write_npy
    from .io.errors import ResourceError
    from .io.writers import check_writable
    from .io.registry import format_for
    from .lidar import LidarConfig, scan

    if not a.out.lower().endswith(".npy"):
        raise UsageError(f"--out must end in .npy, got {a.out!r}")
    rays = a.samples * a.samples
    if rays > a.max_cells:
        raise ResourceError(f"--samples {a.samples} means {rays:,} rays, more than the limit of "
                            f"{a.max_cells:,} (--max-cells)")
    out_dir = os.path.dirname(os.path.abspath(a.out))
    if not os.path.isdir(out_dir):
        raise ValueError(f"output directory does not exist: {out_dir}")
    if os.path.isdir(a.out):
        raise ValueError(f"--out {a.out} is a directory; give a file name ending in .npy")
    check_writable(a.out)
    if os.path.exists(a.out) and os.path.exists(a.dem) and os.path.samefile(a.out, a.dem):
        raise ValueError(f"--out {a.out} is the input DEM: outputs may never replace an input")
    if os.path.exists(a.dem) and format_for(a.dem).kind == "points":
        raise InputError(f"scan needs a DEM (GeoTIFF, or .npy with --cell-size); {a.dem} holds "
                         f"{format_for(a.dem).name} points")
    cfg = LidarConfig(altitude_m=a.altitude, fov_rad=float(np.deg2rad(a.fov)), samples=a.samples,
                      range_sigma_m=a.range_noise, angle_sigma_rad=float(np.deg2rad(a.angle_noise)))
    reporter = _Reporter(enabled=True)

    def work():
        dem = read_dem(a.dem, a.cell_size, max_cells=a.max_cells, nodata=a.nodata)
        reporter(f"tracing {rays:,} rays", rays * 2e-6)
        return dem, scan(dem, cfg, rng=a.seed)

    dem, res = _interruptible(work, reporter)
    if res.points.shape[0] == 0:
        x0, x1, y0, y1 = dem.extent_m
        raise ValueError(f"no ray hit the DEM: the swath ({cfg.swath_m:.4g} m wide) is off the map "
                         f"(x {x0:.4g}..{x1:.4g}, y {y0:.4g}..{y1:.4g} m), or the sensor at {res.sensor_m[2]:.4g} m "
                         f"is below the terrain (up to {dem.z_range_m[1]:.4g} m)")
    write_npy(a.out, res.points)
    _emit(f"scanned {a.dem}: {res.points.shape[0]} points ({res.n_missed} rays missed), "
          f"GSD {cfg.gsd_m:.3f} m, swath {cfg.swath_m:.1f} m -> {a.out}")
    return EXIT_OK


def _read_options(a) -> dict:
    """Reader options from the designate arguments (only those the user gave)."""
    from .io.depth import Intrinsics

    opts = {}
    depth = [a.fx, a.fy, a.cx, a.cy]
    if a.intrinsics and any(v is not None for v in depth):
        raise UsageError("give either --intrinsics FILE or --fx --fy --cx --cy, not both")
    if a.intrinsics:
        opts["intrinsics"] = a.intrinsics
    elif any(v is not None for v in depth):
        if not all(v is not None for v in depth):
            missing = [k for k, v in zip(("--fx", "--fy", "--cx", "--cy"), depth) if v is None]
            raise UsageError(f"depth intrinsics need --fx --fy --cx --cy; missing {' '.join(missing)}")
        opts["intrinsics"] = Intrinsics(a.fx, a.fy, a.cx, a.cy,
                                        a.depth_scale if a.depth_scale is not None else Intrinsics.depth_scale_m)
    if a.depth_scale is not None:
        if "intrinsics" not in opts:
            raise UsageError("--depth-scale applies to depth images: give it with --intrinsics or --fx --fy --cx --cy")
        if a.intrinsics:
            opts["depth_scale_m"] = a.depth_scale   # overrides the file's
    names = {"topic": "topic", "index": "index", "time_ns": "time_ns", "crs": "crs", "cell_size": "cell_size_m",
             "band": "band", "z_unit": "z_unit", "format": "format", "nodata": "nodata"}
    for arg, opt in names.items():
        if getattr(a, arg) is not None:
            opts[opt] = getattr(a, arg)
    if a.time_ns is not None and a.index is not None:
        raise UsageError("give either --index or --time-ns, not both")
    return opts


def _sensor_noise(cloud, position, range_sigma):
    """``SensorNoise`` of ``--sensor-position`` (in the cloud's units), the range sigma given
    or estimated from the cloud (its local-plane height sigma over the median cosine of the
    rays from the vertical)."""
    import numpy as np

    from .sampling import EmpiricalNoise, SensorNoise

    if cloud.frame != "terrain":
        raise UsageError("--sensor-position applies to terrain-frame points (a levelled camera frame has its "
                         "pose: --pose)")
    pts = cloud.points_m()
    o = np.asarray(position, dtype=float) * (cloud.crs.unit_m if cloud.crs is not None else 1.0)
    o[2] = float(position[2]) * cloud.z_unit_m
    v = pts - o
    rho = np.linalg.norm(v, axis=1)
    if not (rho > 0).all() or not (v[:, 2] < 0).mean() > 0.99:
        raise ValueError(f"--sensor-position {','.join(f'{t:g}' for t in position)} is not above the points "
                         "(rays must point down to them)")
    if range_sigma is None:
        cosz = float(np.median(-v[:, 2] / rho))
        range_sigma = float(np.median(EmpiricalNoise().point_sigmas(pts))) / max(cosz, 0.1)
    return SensorNoise(float(range_sigma), tuple(float(t) for t in o))


def cmd_designate(a) -> int:
    import numpy as np

    from .io import Dem, OutputDir, read
    from .io.registry import FORMATS, format_for
    from .level import level_points
    from .outputs import write_outputs
    from .pipeline import MIN_POINTS, run_hda

    cfg = _hda_config(a, gsd=a.gsd)
    if a.range_sigma is not None and a.sensor_position is None:
        raise UsageError("--range-sigma needs --sensor-position (the rays' geometry)")
    if a.sensor_position is not None and a.noise != "auto":
        raise UsageError(f"--sensor-position is used by --noise auto, not --noise {a.noise}")
    opts = _read_options(a)
    fmt_name = opts.pop("format", None)
    fmt = format_for(a.input, fmt_name) if os.path.exists(a.input) else None
    if fmt is not None and "intrinsics" in opts and fmt.name == "geotiff":
        fmt = FORMATS["depth"]
    if fmt is not None and fmt.kind == "dem":
        for flag, given in (("--level", a.level), ("--pose", a.pose), ("--ground-threshold", a.ground_threshold)):
            if given is not None:
                raise UsageError(f"{flag} applies to point clouds and camera data, not to the DEM {a.input}")
    if fmt is not None and "max_points" in fmt.options:
        opts["max_points"] = a.max_points
    if fmt is not None and "max_cells" in fmt.options:
        opts["max_cells"] = a.max_cells
    OutputDir(a.out, inputs=[a.input, a.intrinsics])  # check --out before the work
    reporter = _Reporter(enabled=True)

    def work():
        reporter(f"reading {a.input}")
        data = read(a.input, format=fmt_name, **opts)
        for n in (data.source or {}).get("notes", ()):
            _note(n)
        if isinstance(data, Dem):
            return run_hda(data, cfg, rng=a.seed, progress=reporter), None
        if data.source.get("rows_dropped") and data.n >= MIN_POINTS:
            _warn(f"dropped {data.source['rows_dropped']} rows with NaN or infinite coordinates "
                  f"from {a.input} ({data.n} left)")
        pose = None
        if a.pose is not None:
            x, y, z, r, p, yw = a.pose
            pose = ((x, y, z), tuple(np.deg2rad([r, p, yw])))
        reporter("finding the ground plane")
        if data.n >= MIN_POINTS:
            data = level_points(data, a.level or "auto", pose=pose, slope_tolerance_rad=cfg.thresholds.slope_rad,
                                threshold_m=a.ground_threshold if a.ground_threshold is not None else 0.01,
                                rng=a.seed)
        noise = None
        if a.sensor_position is not None:
            noise = _sensor_noise(data, a.sensor_position, a.range_sigma)
        return run_hda(data, cfg, rng=a.seed, progress=reporter, noise=noise), data.points_m()

    res, points = _interruptible(work, reporter)
    summary = _summary(res)             # before writing: nothing is written for an answer we cannot state
    files, record = write_outputs(res, a.out, figures=not a.no_figures, inputs=[a.input, a.intrinsics],
                                  command="designate", points=points)
    for w in record["warnings"]:
        _warn(w)
    if a.json:
        _emit(json.dumps(record, indent=2))
        return _status_code(res)
    notes = []
    lv = res.level_report
    if lv is not None and (lv.get("estimated") or lv.get("mode") in ("pose", "auto")):
        notes.append(f"level      {lv['frame']}")
    if "target_sensor_frame" in record:
        t = record["target_sensor_frame"]
        notes.append(f"sensor frame target x = {t['x']:.4f}  y = {t['y']:.4f}  z = {t['z']:.4f}")
    notes.append(f"wrote {len(files)} files to {os.path.abspath(a.out)}")
    _emit(summary + "\n" + "\n".join(notes))
    return _status_code(res)


def _montecarlo_algorithm(a, specs):
    """``(thesis, margins, noise, min_psafe, strategies)`` of a campaign (README, "Monte Carlo").

    On the thesis's terrains only, with none of ``--margins``, ``--noise`` and
    ``--min-psafe`` given, every run is designated by the thesis's algorithm (margin none,
    no P(safe)) and by ours (the defaults: margin auto, P(safe), its guard) beside it. Any
    of those options given explicitly runs only what they ask for (the defaults filling
    the others), on any terrain.
    """
    from .hazards import STRATEGIES, THESIS_STRATEGIES
    from .pipeline import HdaConfig
    from .scenarios import SCENARIOS

    d = HdaConfig()
    explicit = a.margins is not None or a.noise is not None or a.min_psafe is not None
    thesis = not explicit and all(t.path is None and t.name in SCENARIOS for t in specs)
    margins = a.margins if a.margins is not None else (d.margin.label,)
    noise = a.noise if a.noise is not None else d.noise
    min_psafe = a.min_psafe if a.min_psafe is not None else "auto"
    strategies = a.strategies if a.strategies is not None else tuple(STRATEGIES)
    if noise == "none":
        needs = [s for s in strategies if STRATEGIES[s].rank == "p_safe"]
        if needs and a.strategies is not None:
            raise UsageError(f"--noise none: strategy {needs[0]!r} needs P(safe); drop it from --strategies "
                             "or drop --noise none")
        strategies = tuple(s for s in strategies if s in THESIS_STRATEGIES) or THESIS_STRATEGIES
        if min_psafe not in ("auto", "none"):
            raise UsageError("--min-psafe needs P(safe): drop --noise none")
    return thesis, margins, noise, min_psafe, strategies


def cmd_montecarlo(a) -> int:
    import numpy as np

    from .lidar import LidarConfig
    from .montecarlo import CampaignConfig, TerrainSpec, run_campaign
    from .pipeline import HdaConfig
    from .scenarios import ALL_SCENARIOS, SCENARIOS

    if a.all and a.terrain:
        raise UsageError("give either --all or --terrain, not both")
    if not a.all and not a.terrain:
        raise UsageError("give --terrain NAME|DEM.tif (repeatable) or --all")
    if a.scheduler is not None and a.workers is not None:
        raise UsageError("give either --workers or --scheduler, not both")
    if not a.out.strip():
        raise UsageError(f"--out must name a directory, got {a.out!r}")
    if a.all:
        specs = tuple(TerrainSpec(n) for n in SCENARIOS)
    else:
        specs = []
        for t in a.terrain:
            if t in ALL_SCENARIOS:
                if a.safe_zone is not None:
                    raise UsageError(f"--safe-zone applies to a DEM file, not to the built-in terrain {t!r}")
                specs.append(TerrainSpec(t))
            elif os.path.exists(t) or os.path.splitext(t)[1].lower() in (".tif", ".tiff", ".npy"):
                if not os.path.exists(t):
                    raise ValueError(f"file not found: {t}")
                if os.path.splitext(t)[1].lower() not in (".tif", ".tiff"):
                    raise ValueError(f"terrain {t!r}: montecarlo takes GeoTIFF DEMs (their cell size and "
                                     "georeference travel with them); save the DEM as a GeoTIFF")
                if a.safe_zone is None:
                    raise UsageError(f"terrain {t!r} needs --safe-zone x0,y0,x1,y1")
                specs.append(TerrainSpec(os.path.splitext(os.path.basename(t))[0], os.path.abspath(t),
                                         a.safe_zone))
            else:
                raise ValueError(f"unknown terrain {t!r}; choose one of {', '.join(ALL_SCENARIOS)} or give a DEM file")
        specs = tuple(specs)
    path = a.path if a.path is not None else ("cloud" if a.sensor == "beam" else "simulator")
    if a.sensor == "beam" and path != "cloud":
        raise UsageError("--sensor beam has no sampling model in the pipeline: it takes --path cloud")
    thesis, margins, noise, min_psafe, strategies = _montecarlo_algorithm(a, specs)
    cfg = CampaignConfig(specs, runs=a.runs, strategies=strategies, seed=a.seed,
                         hda=HdaConfig(distance_form=a.distance_form, noise=noise,
                                       min_psafe=None if min_psafe == "none" else min_psafe),
                         sensor=a.sensor, path=path, thesis=thesis,
                         lidar=LidarConfig(angle_sigma_rad=float(np.deg2rad(a.angle_noise)),
                                           off_nadir_rad=float(np.deg2rad(a.off_nadir))),
                         position_sigma_m=a.position_sigma,
                         attitude_sigma_rad=float(np.deg2rad(a.attitude_sigma)), margins=margins)
    t0 = time.perf_counter()

    def work():
        return run_campaign(cfg, a.out, workers=a.workers, scheduler=a.scheduler, resume=a.resume,
                            progress=not a.no_progress)

    try:
        # in this process the runs' numba kernels hold the main thread: run them in a worker
        # thread so that Ctrl-C is taken at once; Dask's client waits interruptibly itself
        summary = _interruptible(work) if a.workers == 0 else work()
    except KeyboardInterrupt as exc:
        parts = os.path.join(a.out, "parts")
        kept = os.path.isdir(parts) and any(n.endswith(".parquet") for n in os.listdir(parts))
        return _stopped(exc, f"; finished runs are kept in {parts}: rerun the same command with --resume"
                        if kept else "")
    lines = [f"lunarhda montecarlo: {len(specs)} terrain(s) x {a.runs} runs in "
             f"{time.perf_counter() - t0:.1f} s -> {os.path.abspath(a.out)}"]
    if thesis:
        lines.append("strategies by their names: the thesis's algorithm (margin none, no P(safe)); "
                     f"ours:...: ours (margin {', '.join(margins)}, P(safe) and its guard); "
                     "explicit --margins, --noise or --min-psafe run only those")
    from .report import EXCLUDED_MARK, thesis_cells, too_few_runs

    th = {(c["table"], c["terrain"], c["column"]): c for c in thesis_cells(summary)}

    def _th(table, t, st):
        c = th.get((table, t, st))
        return "" if c is None else f"{c['thesis']:g}{EXCLUDED_MARK if c['excluded'] else ''}"

    lines += [f"{'terrain':<14}{'strategy':<30}{'safe %':>7}{'thesis':>8}{'RMSE m':>8}{'thesis':>8}"
              f"{'true safe %':>12}{'lander %':>9}{'no site %':>10}"]
    for t, by in summary.items():
        for st, v in by.items():
            lines.append(f"{t:<14}{st:<30}{100 * v['safe_probability']:>7.0f}{_th('3.3', t, st):>8}"
                         f"{v['rmse_m']:>8.1f}{_th('3.4', t, st):>8}"
                         f"{100 * v['true_safe_rate']:>12.0f}{100 * v['lander_true_safe_rate']:>9.0f}"
                         f"{100 * v['n_no_safe_site'] / v['n']:>10.0f}")
    if th:
        lines.append(f"thesis: Tables 3.3-3.4's value; {EXCLUDED_MARK}: outside our 95 % interval (explained in the report)")
        few = too_few_runs(summary)
        if few is not None:
            lines.append(few)
    from .viewer import view_hook

    for w in view_hook(a.out):          # beside the report's figures
        _warn(w)
    lines.append(f"report: {os.path.join(os.path.abspath(a.out), 'report.md')} (and report.html, view.html)")
    _emit("\n".join(lines))
    return EXIT_OK


def cmd_experiment(a) -> int:
    from .experiment import run_experiment

    t0 = time.perf_counter()
    reporter = _Reporter(enabled=True)
    res = _interruptible(lambda: run_experiment(a.out, strategies=a.strategy, runs=a.runs, seed=a.seed,
                                                progress=reporter), reporter)
    lines = [f"lunarhda experiment: {len(a.strategy)} strategies x {a.runs} run(s) in "
             f"{time.perf_counter() - t0:.1f} s -> {os.path.abspath(a.out)}",
             f"{'strategy':<14}{'run':>4}  {'touchdown x, y [m]':<20}{'error m':>8}{'slope deg':>10}"
             f"{'rock m':>8}  safe"]
    for r in res["runs"]:
        td = r["touchdown"]
        lines.append(f"{r['strategy']:<14}{r['run']:>4}  "
                     + (f"{td[0]:6.2f}, {td[1]:6.2f}      " if td else "no safe site        ")
                     + (f"{r['position_error_m']:8.3f}{r['true_slope_deg']:10.1f}{r['max_rock_height_m']:8.3f}"
                        if td else f"{'':26}")
                     + f"  {'yes' if r['safe'] else 'NO'}")
    _emit("\n".join(lines))
    return EXIT_OK


# ---------------------------------------------------------------- lunarhda warmup (issue 22)

#: the commands ``lunarhda warmup`` runs, each on a small input through its own code path
#: (a kernel compiles for its argument types, not its sizes: a small run compiles what a
#: large one does). montecarlo, experiment and descent share most kernels with these.
WARMUP_COMMANDS = ("designate", "demo", "scan", "map")


def _warmup_steps(work_dir: str, commands):
    """``(label, fn)`` of each warm-up run; ``fn()`` runs it in ``work_dir``."""
    import numpy as np

    from .io import write_geotiff
    from .lidar import LidarConfig
    from .terrain import Dem, table31_scenario

    rng = np.random.default_rng(0)
    j = functools.partial(os.path.join, work_dir)
    # 3000 points on 30 m x 30 m of gently rough ground, as a small frame would give
    pts = np.column_stack([rng.uniform(0, 30, 3000), rng.uniform(0, 30, 3000), rng.normal(0, 0.02, 3000)])
    dem = Dem(rng.normal(0.0, 0.02, (96, 96)), 0.5, (1000.0, 2000.0), "EPSG:32615")

    def command(*argv):
        def run():
            args = build_parser().parse_args([str(x) for x in argv])
            args.func(args)
        return run

    def demo():
        dflt = build_parser().parse_args(["demo", "--out", j("demo")])
        sc = table31_scenario(0, size_m=30.0, cell_size_m=0.3)
        _demo_work(sc, LidarConfig(altitude_m=150.0, samples=34), _hda_config(dflt), 0)

    steps = []
    if "designate" in commands:
        from .io.pcd import lzf_decompress

        np.save(j("cloud.npy"), pts)
        # a binary_compressed PCD's LZF block: one literal run of 3 bytes
        steps.append(("designate PCD (LZF)", lambda: lzf_decompress(bytes([2, 1, 2, 3]), 3)))
        write_geotiff(j("dem.tif"), dem)
        steps += [("designate points", command("designate", j("cloud.npy"), "--out", j("des-points"),
                                                 "--no-figures")),
                  ("designate DEM", command("designate", j("dem.tif"), "--out", j("des-dem"),
                                              "--no-figures"))]
    if "demo" in commands:
        steps.append(("demo", demo))
    if "scan" in commands:
        np.save(j("dem.npy"), dem.z_m)
        steps.append(("scan", command("scan", j("dem.npy"), "--cell-size", 0.5, "--altitude", 100,
                                      "--samples", 40, "--out", j("scan.npy"))))
    if "map" in commands:
        from .psafe import LanderSiteProbability
        from .regionmap import RegionMapConfig

        steps.append(("map", lambda: _warm_map(RegionMapConfig(), LanderSiteProbability("thesis"), j("map"))))
    return steps


def _warm_map(cfg, hook, work_dir: str):
    """``map_region`` with ``cfg`` on a small made-up DTM, in this process: its kernels,
    compiled here once, are loaded by the Dask workers (each would compile them itself)."""
    from dataclasses import replace

    import numpy as np

    from .io import write_geotiff
    from .regionmap import map_region
    from .terrain import Dem

    os.makedirs(work_dir, exist_ok=True)
    dtm = os.path.join(work_dir, "dtm.tif")
    rng = np.random.default_rng(0)
    write_geotiff(dtm, Dem(rng.normal(0.0, 0.02, (96, 96)), 0.5, (1000.0, 2000.0), "EPSG:32615"))
    cfg = replace(cfg, tile=max(cfg.tile, 128))     # the kernels, not the tiling, are the point
    map_region(dtm, os.path.join(work_dir, "out"), cfg, workers=0, progress=False, site_probability=hook)


#: ``lunarhda warmup``'s second process: kernels that the first process's runs need late or not
#: at all (the exact plane fit is needed after the regrid's kernels; the fast fit and its
#: consensus by ``map``; the ray tracer by ``demo`` and ``scan``), compiled beside them so that
#: a cold warm-up takes about the longer of the two instead of their sum
_SIDE = ("import json, sys\nfrom lunarhda.cli import _warm_side\n"
         "print('SIDE' + json.dumps(_warm_side(sys.argv[1:])), flush=True)\n")


def _warm_side(commands) -> list:
    """The second warm-up process's runs (``_SIDE``); returns ``[(kernel, seconds), ...]`` compiled."""
    import numpy as np

    from .core._jit import compile_watch
    from .lidar import LidarConfig, scan
    from .planes import PlaneFitConfig, fit_planes
    from .terrain import Dem

    watch = compile_watch()
    rng = np.random.default_rng(0)
    dem = Dem(rng.normal(0.0, 0.02, (40, 40)), 0.5, (1000.0, 2000.0), "EPSG:32615")
    if {"designate", "demo"} & set(commands):
        fit_planes(dem, PlaneFitConfig(method="exact"), 0)
    if "map" in commands:
        fit_planes(dem, PlaneFitConfig(method="fast"), 0)
    if {"demo", "scan"} & set(commands):
        scan(dem, LidarConfig(altitude_m=60.0, samples=16), 0)
    return [list(x) for x in watch.log]


def cmd_warmup(a) -> int:
    """Run each command on a small input so that numba compiles (or loads) its kernels.

    Prints each compiled kernel and its time; a second run finds them in the cache and
    compiles nothing.
    """
    import tempfile

    import numba

    from .core._jit import compile_watch

    bad = [c for c in a.commands if c not in WARMUP_COMMANDS]
    if bad:
        raise UsageError(f"warmup: unknown command {bad[0]!r}; choose from {', '.join(WARMUP_COMMANDS)} "
                         "(or none: all)")
    watch = compile_watch()
    commands = tuple(dict.fromkeys(a.commands)) or WARMUP_COMMANDS
    where = numba.config.CACHE_DIR or "beside the package's sources (__pycache__), or numba's user cache"
    _stdout(f"lunarhda warmup: {', '.join(commands)}; numba cache: {where}")
    reporter = _Reporter(enabled=True, compiling_only=True)
    t_all, n_all = time.perf_counter(), len(watch.log)
    global _WARMING_UP
    side = None
    if a.jobs > 1 and {"designate", "demo", "map", "scan"} & set(commands):
        import subprocess

        # the same package as this process (a checkout on PYTHONPATH or the installed one)
        here = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
        env = dict(os.environ, PYTHONPATH=os.pathsep.join(filter(None, [here, os.environ.get("PYTHONPATH")])))
        side = subprocess.Popen([sys.executable, "-c", _SIDE, *commands], stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True, env=env)
    with tempfile.TemporaryDirectory(prefix="lunarhda-warmup-") as tmp:
        steps = _warmup_steps(tmp, commands)
        _WARMING_UP = True
        try:
            for label, fn in steps:
                t0, n0 = time.perf_counter(), len(watch.log)
                reporter(f"warmup {label}")
                _interruptible(fn, reporter)
                _WARNINGS.clear()       # what a run on made-up ground says is not for the user
                new = watch.log[n0:]
                dt = time.perf_counter() - t0
                if new:
                    lines = [f"  {label:<20} compiled {len(new)} kernel{'s' * (len(new) != 1)} in {dt:.1f} s"]
                    lines += [f"    {s:6.1f} s  {name}" for name, s in sorted(new, key=lambda x: -x[1])]
                else:
                    lines = [f"  {label:<20} nothing to compile (loaded from the cache; {dt:.1f} s)"]
                _stdout("\n".join(lines))
                if side is not None and side.poll() is not None:
                    n_all -= _side_report(side)
                    side = None
            if side is not None:
                reporter("warmup: waiting for the second process")
                side.wait()
                n_all -= _side_report(side)
                side = None
        finally:
            _WARMING_UP = False
            if side is not None:            # interrupted: the second process goes too
                side.kill()
                side.wait()
    n = len(watch.log) - n_all
    _emit(f"lunarhda warmup: {n} kernel{'s' * (n != 1)} compiled, {time.perf_counter() - t_all:.1f} s"
          + ("; later runs load them from the cache" if n else "; the cache was warm"))
    return EXIT_OK


def _side_report(side) -> int:
    """Print what the second warm-up process compiled; returns how many kernels."""
    out, err = side.communicate()
    line = next((ln for ln in out.splitlines() if ln.startswith("SIDE")), None)
    if side.returncode != 0 or line is None:
        # said, not fatal: the first process compiles whatever the second did not
        _stdout(f"  second process      failed (exit {side.returncode}): "
                f"{(err.strip().splitlines() or ['no message'])[-1]}; its kernels compile in this one")
        return 0
    new = json.loads(line[4:])
    if new:
        total = sum(t for _, t in new)
        lines = [f"  in parallel          compiled {len(new)} kernel{'s' * (len(new) != 1)} in {total:.1f} s"]
        lines += [f"    {t:6.1f} s  {name}" for name, t in sorted(new, key=lambda x: -x[1])]
    else:
        lines = ["  in parallel          nothing to compile (loaded from the cache)"]
    _stdout("\n".join(lines))
    return len(new)


# ---------------------------------------------------------------- lunarhda map (issue 12)

def _add_map_parser(sub):
    from .hazards import THESIS_STRATEGIES
    from .io.geotiff import Z_UNITS
    from .regionmap import RegionMapConfig

    D = RegionMapConfig()
    m = sub.add_parser("map", help="landing-region maps and ranked sites from a large DTM "
                                   "(tiled, out of core, on Dask)", epilog=EPILOG)
    m.add_argument("dtm", help="DTM raster (GeoTIFF / COG): square pixels, a projected CRS, "
                               "nodata = unknown")
    m.add_argument("--out", required=True, help="output directory (new, empty, or --resume)")
    m.add_argument("--footprint", type=_num(float, 0), default=D.hda.footprint.size_m, metavar="M",
                   help="lander footprint, m (default %(default)s)")
    m.add_argument("--slope-tol", type=_num(float, 0, hi=90), default=D.hda.thresholds.slope_deg,
                   metavar="DEG", help="slope tolerance A_THR, degrees (default %(default)s)")
    m.add_argument("--roughness-tol", type=_num(float, 0), default=D.hda.thresholds.roughness_m,
                   metavar="M", help="roughness tolerance R_THR, m (default %(default)s)")
    m.add_argument("--strategy", choices=THESIS_STRATEGIES, default=D.hda.strategy,
                   help="cost maps to integrate (default %(default)s)")
    m.add_argument("--method", choices=("fast", "exact"), default=D.hda.planes.method,
                   help="smooth planes: the full-resolution fast method (default) or LMedS on "
                        "every window point")
    m.add_argument("--tile", type=_num(int, 8, lo_open=False), default=D.tile, metavar="N",
                   help="tile side, cells (default %(default)s)")
    m.add_argument("--sites", type=_num(int, 1, lo_open=False), default=D.sites, metavar="K",
                   help="landing sites to rank (default %(default)s)")
    m.add_argument("--min-separation", type=_num(float, 0), default=D.min_separation_m,
                   metavar="M", help="least distance between ranked sites, m (default: 10 footprints)")
    m.add_argument("--seed", type=_num(int, 0, lo_open=False), default=D.seed,
                   help="seed of the LMedS triples (default %(default)s)")
    m.add_argument("--dtype", choices=("float32", "float64"), default=D.dtype,
                   help="sample type of the float rasters (default %(default)s)")
    m.add_argument("--band", type=_num(int, 1, lo_open=False), default=D.band, metavar="N",
                   help="elevation band of a multi-band raster")
    m.add_argument("--nodata", type=_num(float), default=D.nodata, metavar="V",
                   help="declare a stored value as nodata (unknown), e.g. --nodata -9999, beside any the file declares")
    m.add_argument("--z-unit", choices=sorted(Z_UNITS), default=D.z_unit, metavar="UNIT",
                   help="elevation unit when the file does not say (default: the CRS's unit)")
    where = m.add_mutually_exclusive_group()
    where.add_argument("--workers", type=_num(int, 0, lo_open=False), default=None,
                       help="Dask workers on this machine (default: one per core; 0 = in this "
                            "process)")
    where.add_argument("--scheduler", default=None, metavar="tcp://HOST:PORT",
                       help="run on an existing Dask cluster (its workers must see the paths)")
    m.add_argument("--resume", action="store_true", help="continue an interrupted run")
    m.add_argument("--no-progress", action="store_true", help="no progress and ETA on stderr")
    m.add_argument("--lander", default=None, metavar="PRESET|FILE",
                   help="also score each ranked site's lander P(safe) (sites.csv p_safe): a preset or "
                        ".json/.yaml file")
    m.add_argument("--height-sigma", type=_sigma("height sigma"), default=None, metavar="M",
                   help="with --lander: height sigma of the DTM's nodes, m (default: estimated per site "
                        "from the DTM, which errs large)")
    _add_common(m)
    m.set_defaults(func=cmd_map)


def cmd_map(a) -> int:
    from dataclasses import replace

    from .hazards import HazardThresholds
    from .regionmap import RegionMapConfig, map_region

    if not a.out.strip():
        raise UsageError(f"--out must name a directory, got {a.out!r}")
    _check_tolerances(a.footprint, a.roughness_tol)
    D = RegionMapConfig()
    hda = replace(D.hda, planes=replace(D.hda.planes, footprint=replace(D.hda.footprint,
                                                                        size_m=a.footprint),
                                        method=a.method),
                  thresholds=HazardThresholds.from_degrees(a.slope_tol, a.roughness_tol),
                  strategy=a.strategy)
    cfg = replace(D, hda=hda, tile=a.tile, sites=a.sites, min_separation_m=a.min_separation,
                  seed=a.seed, dtype=a.dtype, band=a.band, z_unit=a.z_unit, nodata=a.nodata)
    if a.height_sigma is not None and a.lander is None:
        raise UsageError("--height-sigma applies with --lander")
    hook = None
    if a.lander is not None:
        _check_lander_option(a)
        from .psafe import LanderSiteProbability

        hook = LanderSiteProbability(a.lander, a.height_sigma)
    t0 = time.perf_counter()
    reporter = _Reporter(enabled=not a.no_progress, compiling_only=True)

    def warm():
        import tempfile

        with tempfile.TemporaryDirectory(prefix="lunarhda-map-warm-") as tmp:
            try:
                _warm_map(cfg, hook, tmp)
            except Exception:       # only a head start: the run itself says what is wrong
                pass

    def before_workers():
        # a LocalCluster's workers would each compile a cold cache's kernels while the ETA
        # waits for their first tile: compile them here, once, saying so
        reporter("map, before the workers start")
        _interruptible(warm, reporter)

    def work():
        return map_region(a.dtm, a.out, cfg, workers=a.workers, scheduler=a.scheduler,
                          resume=a.resume, progress=not a.no_progress, site_probability=hook,
                          before_workers=before_workers if a.scheduler is None else None)

    try:
        # in this process the kernels hold the main thread: run them in a worker thread so
        # that Ctrl-C is taken at once; Dask's client waits interruptibly itself
        if a.workers == 0:
            reporter("map")
            res = _interruptible(work, reporter)
        else:
            res = work()
    except KeyboardInterrupt as exc:
        parts = os.path.join(a.out, "parts")
        return _stopped(exc, f"; finished tiles are kept in {parts}: rerun the same command with --resume"
                        if os.path.isdir(parts) else "")
    for n in res.record.get("notes", ()):
        _note(n)
    from .viewer import view_hook

    for w in view_hook(res.out_dir):    # beside quicklook.png
        _warn(w)
    rows, cols = res.shape
    lines = [f"lunarhda map: {rows} x {cols} cells at {res.cell_size_m:g} m in "
             f"{time.perf_counter() - t0:.1f} s ({res.tiles_computed} tiles computed, "
             f"{res.tiles_reused} reused) -> {res.out_dir}",
             "weights    " + "  ".join(f"{k} {v:.3f}" for k, v in res.weights.items())]
    if not res.sites:
        lines.append("status     NO SAFE SITE: every cell is a hazard, unknown, or too close "
                     "to the map edge")
    else:
        lines.append(f"{'rank':>4} {'x':>14} {'y':>14} {'cost':>7} {'slope deg':>9} "
                     f"{'rough m':>8} {'rock m':>8} {'slant m':>8}" + (f"{'P(safe)':>8}" if hook else ""))
        for s in res.sites:
            lines.append(f"{s.rank:>4} {s.x:>14.2f} {s.y:>14.2f} {s.cost:>7.4f} {s.slope_deg:>9.2f} "
                         f"{s.roughness_m:>8.3f} {s.distance_rock_m:>8.1f} {s.distance_slant_m:>8.1f}"
                         + (f"{s.p_safe:>8.4f}" if hook else ""))
    vec = [f for f in res.files if f.startswith("sites.") and f.endswith((".gpkg", ".geojson"))]
    lines.append(f"sites: {os.path.join(res.out_dir, (vec or ['sites.csv'])[0])} (and "
                 + ", ".join(vec[1:] + ["sites.csv", "quicklook.png"]) + ")")
    _emit("\n".join(lines))
    return EXIT_OK if res.sites else EXIT_NO_SAFE_SITE


# ---------------------------------------------------------------- lunarhda descent (issue 13)

def _add_descent_parser(sub):
    from .descent import DescentConfig, SELECTIONS
    from .descentcampaign import Dispersion
    from .registration import REGISTRATION_MODES

    D = DescentConfig()
    g = sub.add_parser("descent", help="simulated powered descent: multi-frame mapping, P(safe) and "
                                       "re-designation (one descent, or a campaign with --runs)", epilog=EPILOG)
    g.add_argument("--terrain", action="append", metavar="NAME|DEM",
                   help="built-in terrain (steep, rough, lunar-steep, lunar-rough, lunar-smooth, rock-carpet, "
                        "...) or a DEM (GeoTIFF, .npy with --cell-size); repeatable with --runs")
    g.add_argument("--all", action="store_true", help="with --runs: the thesis's five terrains and the margins "
                                                       "work's carpets and rolling ground")
    g.add_argument("--cell-size", type=_num(float, 0), default=None, metavar="M", help="cell size of a .npy DEM, m")
    g.add_argument("--lander", default="thesis", metavar="PRESET|FILE",
                   help="lander preset (thesis, quadrotor) or .json/.yaml file (default %(default)s)")
    f = g.add_mutually_exclusive_group()
    f.add_argument("--frames", type=_num(int, 1, lo_open=False), default=None, metavar="N",
                   help=f"frames from the start to the commit height (default {D.frames})")
    f.add_argument("--rate", type=_num(float, 0, hi=1000, hi_open=False), default=None, metavar="HZ",
                   help="one frame every 1/HZ s instead")
    g.add_argument("--selection", choices=SELECTIONS, default=D.selection,
                   help="re-designate by P(safe) or by the thesis's integrated cost (default %(default)s)")
    g.add_argument("--registration", choices=REGISTRATION_MODES, default=D.registration,
                   help="register each frame to the fused map before fusing it (auto), or fuse every frame "
                        "with the navigation pose (none) (default %(default)s)")
    g.add_argument("--site", type=_floats("x,y"), default=None, metavar="x,y",
                   help="nominal site in the DEM's frame, m (default: its centre)")
    g.add_argument("--map-size", type=_num(float, 0), default=None, metavar="M",
                   help=f"side of the fused map, m (default {D.map_size_m:g}; a campaign sizes it to the envelope)")
    g.add_argument("--gsd", type=_num(float, 0), default=D.cell_size_m, metavar="M",
                   help="grid spacing of the fused map, m (default %(default)s)")
    g.add_argument("--pixels", type=_num(int, 2, lo_open=False, hi=2048, hi_open=False), default=D.lidar.pixels,
                   metavar="N", help="flash lidar pixels per side (default %(default)s)")
    g.add_argument("--max-accel", type=_num(float, 0, hi=100), default=None, metavar="M/S2",
                   help=f"lateral acceleration for diverts (default {D.divert.max_accel_mps2:g}; a campaign sets it "
                        "from --envelope)")
    g.add_argument("--commit-height", type=_num(float, 0), default=D.divert.commit_height_m, metavar="M",
                   help="target frozen below this height above the site (default %(default)s)")
    g.add_argument("--nav-position-sigma", type=_num(float, 0, lo_open=False, hi=1e4),
                   default=D.navigation.position_sigma_m, metavar="M", help="navigation position bias, 1 sigma")
    g.add_argument("--nav-attitude-sigma", type=_num(float, 0, lo_open=False, hi=5.0),
                   default=math.degrees(D.navigation.attitude_sigma_rad), metavar="DEG",
                   help="navigation attitude bias, 1 sigma")
    g.add_argument("--runs", type=_num(int, 1, lo_open=False), default=None, metavar="N",
                   help="campaign: N dispersed descents per terrain, multi-frame against single-shot")
    g.add_argument("--workers", type=_num(int, 0, lo_open=False), default=None,
                   help="campaign: Dask workers (default one per core; 0 = in this process)")
    g.add_argument("--envelope", type=_num(float, 0, hi=1000), default=None, metavar="M",
                   help=f"campaign: radius of the divert envelope at the first frame, which holds the terrain's "
                        f"safe zone and sets the divert budget and the map (default {Dispersion().envelope_radius_m:g})")
    g.add_argument("--resume", action="store_true",
                   help="campaign: continue the one in --out (same parameters), computing only missing descents")
    g.add_argument("--seed", type=_num(int, 0, lo_open=False), default=0)
    g.add_argument("--out", required=True, help="output directory")
    g.add_argument("--no-figures", action="store_true")
    g.add_argument("--json", action="store_true", help="print result.json instead of the summary")
    _add_common(g)
    g.set_defaults(func=cmd_descent)


def _descent_config(a):
    from dataclasses import replace

    from .descent import DescentConfig, DivertModel, FlashLidar, NavigationError

    _check_lander_option(a)
    D = DescentConfig()
    frames = a.frames if a.frames is not None else (None if a.rate is not None else D.frames)
    return DescentConfig(divert=replace(D.divert, commit_height_m=a.commit_height,
                                        max_accel_mps2=D.divert.max_accel_mps2 if a.max_accel is None
                                        else a.max_accel),
                         navigation=replace(D.navigation, position_sigma_m=a.nav_position_sigma,
                                            attitude_sigma_rad=math.radians(a.nav_attitude_sigma)),
                         lidar=replace(D.lidar, pixels=a.pixels), lander=a.lander, selection=a.selection,
                         frames=frames, rate_hz=a.rate, cell_size_m=a.gsd,
                         map_size_m=D.map_size_m if a.map_size is None else a.map_size,
                         site_xy_m=a.site, registration=a.registration)


def cmd_descent(a) -> int:
    from .io import OutputDir, write_json
    from .io.writers import nan_to_none
    from .scenarios import ALL_SCENARIOS
    from .viewer import VIEW_NAME, view_hook

    if a.all and a.terrain:
        raise UsageError("give either --all or --terrain, not both")
    if a.runs is None:
        if a.all or not a.terrain or len(a.terrain) != 1:
            raise UsageError("give one --terrain NAME|DEM (or --runs N with --terrain ... / --all for a campaign)")
        for opt, v in (("--workers", a.workers), ("--envelope", a.envelope), ("--resume", a.resume or None)):
            if v is not None:
                raise UsageError(f"{opt} applies to a campaign (--runs N)")
    else:
        for opt, v, why in (("--site", a.site, "a campaign places the site around the terrain's safe zone"),
                            ("--map-size", a.map_size, "a campaign sizes the map to the divert envelope (--envelope)"),
                            ("--max-accel", a.max_accel, "a campaign sets the divert budget from --envelope")):
            if v is not None:
                raise UsageError(f"{opt} applies to one descent; {why}")
    cfg = _descent_config(a)
    reporter = _Reporter(enabled=True)
    if a.runs is not None:
        from .descentcampaign import (CAMPAIGN_TERRAINS, DescentCampaignConfig, Dispersion, report_lines,
                                      run_descent_campaign)

        terrains = CAMPAIGN_TERRAINS if a.all else tuple(a.terrain or ())
        if not terrains:
            raise UsageError("give --terrain NAME (repeatable) or --all")
        for t in terrains:
            if t not in ALL_SCENARIOS:
                raise ValueError(f"a descent campaign takes built-in terrains ({', '.join(ALL_SCENARIOS)}), got {t!r}")
        disp = Dispersion() if a.envelope is None else Dispersion(envelope_radius_m=a.envelope)
        ccfg = DescentCampaignConfig(tuple(terrains), runs=a.runs, seed=a.seed, descent=cfg, dispersion=disp)
        t0 = time.perf_counter()

        def work():
            return run_descent_campaign(ccfg, a.out, workers=a.workers, resume=a.resume, progress=True)

        try:
            # in this process the kernels hold the main thread (a worker thread takes Ctrl-C);
            # Dask's client waits interruptibly itself
            rows, summary = _interruptible(work) if a.workers == 0 else work()
        except KeyboardInterrupt as exc:
            parts = os.path.join(a.out, "parts")
            kept = os.path.isdir(parts) and any(n.endswith(".json") for n in os.listdir(parts))
            return _stopped(exc, f"; finished descents are kept in {parts}: rerun the same command with --resume"
                            if kept else "")
        elapsed = time.perf_counter() - t0
        if a.json:
            with open(os.path.join(a.out, "summary.json")) as fh:
                _emit(fh.read().rstrip("\n"))
            return EXIT_OK
        _emit("\n".join([f"lunarhda descent: {len(terrains)} terrain(s) x {a.runs} runs in {elapsed:.1f} s "
                         f"-> {os.path.abspath(a.out)}"] + report_lines(summary)))
        return EXIT_OK

    from .io import read_dem
    from .scenarios import make_scenario

    t = a.terrain[0]
    if t in ALL_SCENARIOS:
        if a.cell_size is not None:
            raise UsageError(f"--cell-size applies to a .npy DEM, not to the built-in terrain {t!r}")
        inputs = []
    elif os.path.exists(t) or os.path.splitext(t)[1].lower() in (".tif", ".tiff", ".npy"):
        inputs = [t]
    else:
        raise ValueError(f"unknown terrain {t!r}; choose one of {', '.join(ALL_SCENARIOS)} or give a DEM file")
    OutputDir(a.out, inputs=inputs)  # check --out before the work

    def work():
        from .descent import simulate_descent

        if inputs:
            reporter(f"reading {t}")
            dem = read_dem(t, a.cell_size)
        else:
            reporter(f"building the {t} terrain")
            dem = make_scenario(t, a.seed).dem
        return dem, simulate_descent(dem, cfg, a.seed, keep_maps=not a.no_figures, progress=reporter)

    dem, res = _interruptible(work, reporter)
    rec = nan_to_none(dict(res.to_record(), terrain=t, seed=a.seed))
    files = []
    with OutputDir(a.out, inputs=inputs, command="descent") as stage:
        if not a.no_figures:
            from .descentplots import descent_figures

            files += descent_figures(stage.path, res, dem)
        rec["files"] = sorted(files + ["result.json"] + ([] if a.no_figures else [VIEW_NAME]))
        write_json(stage.file("result.json"), rec)
        if not a.no_figures:
            for w in view_hook(stage.path, rec, stage.file("result.json")):
                _warn(w)
    ft = rec["frame_time"]
    final = res.frames[-1]
    code = EXIT_OK if final.status == "ok" else EXIT_NO_SAFE_SITE
    if a.json:
        _emit(json.dumps(rec, indent=2))
        return code
    td, ss = res.touchdown, res.single_shot
    period = ft["frame_period_ms"]
    lines = [f"lunarhda descent: {t}, {len(res.frames)} frames from {res.frames[0].height_m:.0f} m to "
             f"{final.height_m:.0f} m ({cfg.selection}), seed {a.seed}",
             f"target     ({res.target_xy_m[0]:.2f}, {res.target_xy_m[1]:.2f}) m, chosen at {res.final_choice_height_m:.0f} m, "
             f"divert {res.divert_m:.1f} m, {res.n_retargets} retarget(s), "
             f"{len(rec['unreachable_rejections'])} frame(s) with sites rejected as unreachable"
             + ("" if final.status == "ok" else "; NO SAFE SITE in reach at the last frame"),
             f"touchdown  ({td.xy_m[0]:.2f}, {td.xy_m[1]:.2f}) m, {td.position_error_m:.2f} m from the target: "
             f"disc rule {'safe' if td.disc_safe else 'UNSAFE'}, lander rule {'safe' if td.lander_safe else 'UNSAFE'}",
             f"single-shot (first frame) target ({res.single_shot_target_xy_m[0]:.2f}, "
             f"{res.single_shot_target_xy_m[1]:.2f}) m: touchdown {'safe' if ss.safe else 'UNSAFE'}",
             f"lateral delta-v {res.terminal.lateral_delta_v_mps:.2f} m/s (propellant "
             f"{100 * res.terminal.propellant_fraction:.2f} % at {cfg.divert.isp_s:g} s), peak divert acceleration "
             f"{res.terminal.max_divert_accel_mps2:.3g} of {cfg.divert.max_accel_mps2:g} m/s^2; terminal descent "
             f"{res.terminal.duration_s:.0f} s at {res.terminal.rate_mps:g} m/s",
             _registration_line(res),
             f"frame time median {ft['median_processing_ms']:.0f} ms, max {ft['max_processing_ms']:.0f} ms against a "
             + (f"{period:.0f} ms frame period" if period is not None else "single frame")
             + f" and the {ft['real_time_target_ms']:g} ms target"
             + ("" if ft["within_period"] else ": SLOWER than the frame period"),
             f"wrote {len(rec['files'])} files to {os.path.abspath(a.out)}"]
    _emit("\n".join(lines))
    return code


def _registration_line(res) -> str:
    """The summary's registration line: frames registered or refused, misregistration before/after."""
    import numpy as np

    later = res.frames[1:]
    if res.config.registration == "none":
        return "registration off: every frame fused with the navigation pose"
    if not later:
        return "registration: one frame, nothing to register"
    done = [f for f in later if f.registration == "registered"]
    refused = [f.registration for f in later if f.registration != "registered"]
    line = f"registration: {len(done)} of {len(later)} frames registered to the map"
    if done:
        line += (f", misregistration RMS median {np.median([f.misregistration_rms_m for f in done]):.3f} m -> "
                 f"{np.median([f.residual_rms_m for f in done]):.3f} m (truth)")
    if refused:
        line += f"; {len(refused)} kept the navigation position ({refused[0]})"
    return line


# ---------------------------------------------------------------- lunarhda view (issue 24)

def cmd_view(a) -> int:
    from .viewer import ViewerOutError, check_out, write_view

    if a.out is not None:
        try:        # a bad --out is a bad option (exit 2): never a file of the result, never a non-page
            check_out(a.result_dir, a.out)
        except ViewerOutError as exc:
            raise UsageError(str(exc)) from None
    path = write_view(a.result_dir, a.out)
    _emit(f"wrote {os.path.abspath(path)}")
    return EXIT_OK


# ------------------------------------------------------------------ parser

EPILOG = ("exit codes: 0 success, 3 no safe site, 1 bad input or runtime error, 2 usage error, "
          "130 interrupted, 143 terminated")
STREAM_EPILOG = ("a bag from point clouds (N x 3 arrays, m, camera frame), with rosbags installed:\n"
                 "  from lunarhda.io.bag import write_pointcloud2_bag\n"
                 "  write_pointcloud2_bag('my_bag', '/tof/points', [cloud1, cloud2, ...])\n"
                 "(a ROS 2 bag, one PointCloud2 message a cloud), then: lunarhda stream my_bag --out out\n\n"
                 + EPILOG)


def _add_stream_parser(sub, dflt):
    from .stream import STREAM_LEVELS

    g = sub.add_parser("stream", help="every PointCloud2 message of a bag topic, in order, fused frame by frame "
                                      "(map, P(safe) and target after each)", epilog=STREAM_EPILOG,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    g.add_argument("bag", help="ROS 1 .bag, or a ROS 2 bag (directory, .db3 or .mcap)")
    g.add_argument("--topic", default=None, help="PointCloud2 topic (required when the bag has several)")
    g.add_argument("--out", required=True, help="output directory")
    g.add_argument("--level", choices=STREAM_LEVELS, default="auto",
                   help="sensor frame to level frame, from the first frame and kept (a static sensor): auto "
                        "(default, as designate: straight down; a tilted ground plane is kept as a slope and "
                        "the run warns), estimate (its dominant plane declared level), camera-down, or none "
                        "(terrain-frame points)")
    g.add_argument("--pose", type=_pose, default=None, metavar="x,y,z,roll,pitch,yaw",
                   help="a fixed sensor pose for every frame, in the terrain frame (m, degrees; Z-Y-X): at zero "
                        "attitude the camera looks straight down, image right = +x")
    g.add_argument("--gsd", type=_num(float, 0), default=None, metavar="M",
                   help="grid spacing, m (default: the first frame's mean point spacing)")
    g.add_argument("--pad", type=_num(float, 0, lo_open=False), default=0.0, metavar="M",
                   help="margin around the first frame's extent, m (later frames may reach it)")
    g.add_argument("--max-points", type=_num(int, 16, lo_open=False), default=50_000_000, metavar="N",
                   help="refuse messages of more points (default %(default)s)")
    _add_hda_options(g, dflt)
    _add_psafe_options(g, dflt)
    _add_common(g)
    g.set_defaults(func=cmd_stream)


def _check_lander_option(a):
    """``--lander`` of every command: a name that is neither a preset nor a .json/.yaml file is
    a bad option value (exit 2); a file that is missing or invalid stays bad input (exit 1)."""
    from .lander import LANDER_PRESETS

    if a.lander is not None and a.lander not in LANDER_PRESETS and \
            os.path.splitext(a.lander)[1].lower() not in (".json", ".yaml", ".yml"):
        raise UsageError(f"--lander {a.lander!r}: unknown lander; choose a preset "
                         f"({', '.join(sorted(LANDER_PRESETS))}) or a .json/.yaml file")


def cmd_stream(a) -> int:
    """``lunarhda stream BAG``: one read of the bag, every message of the topic in order into a
    ``FrameStream``; result.json gets the per-frame records and timings (``stream``), the
    rasters and vectors are the last fused frame's map, through ``write_outputs``. Frames are
    numbered from 1 (messages and records); a frame with too few finite points is recorded
    as skipped, with its reason, and the stream goes on."""
    import numpy as np

    from .io import OutputDir
    from .io.bag import iter_bag_points
    from .log import stage
    from .outputs import write_outputs
    from .stream import FrameSkipped, FrameStream

    if a.pose is not None and a.level not in ("auto", "camera-down"):
        raise UsageError(f"--pose gives the level frame; it cannot be combined with --level {a.level}")
    cfg = _hda_config(a, gsd=a.gsd)
    pose = None
    if a.pose is not None:
        x, y, z, r, p, yw = a.pose
        pose = ((x, y, z), tuple(np.deg2rad([r, p, yw])))      # --pose in degrees, FrameStream in radians
    OutputDir(a.out, inputs=[a.bag])          # check --out before the work
    reporter = _Reporter(enabled=True)

    def work():
        fs = FrameStream(cfg, level=a.level, pose=pose, pad_m=a.pad, rng=a.seed)
        frames, info, t_start = [], {}, time.perf_counter()
        stage(reporter, f"reading {a.bag}")          # logged, and told to the reporter
        t0 = time.perf_counter()
        for pts, info in iter_bag_points(a.bag, a.topic, a.max_points):
            read_ms = 1e3 * (time.perf_counter() - t0)
            number, where = info["index"] + 1, f"{a.bag}: topic {info['topic']}, frame {info['index'] + 1}"
            last = frames[-1]["timings_ms"]["total"] / 1e3 if frames else None
            stage(reporter, f"frame {number}/{info['messages']} of {info['topic']}", last)
            try:
                f = fs.add(pts, timestamp_ns=info["timestamp_ns"])
            except FrameSkipped as exc:
                _warn(f"{where}/{info['messages']} {exc.reason}")
                frames.append({"frame": number, "timestamp_ns": info["timestamp_ns"], "points": exc.n_points,
                               "status": "skipped", "reason": exc.reason, "warnings": [],
                               "timings_ms": {"read": round(read_ms, 3),
                                              "total": round(1e3 * (time.perf_counter() - t0), 3)}})
                t0 = time.perf_counter()
                continue
            except ValueError as exc:        # the frame's own input error: name the bag, topic and frame
                raise ValueError(f"{where}/{info['messages']}: {exc}") from None
            rec = f.to_record()          # its warnings in it; the last frame's are printed
            rec["timings_ms"] = {"read": round(read_ms, 3), **rec["timings_ms"]}
            rec["timings_ms"]["total"] = round(rec["timings_ms"]["total"] + read_ms, 3)
            frames.append(rec)
            t0 = time.perf_counter()
        if fs.last is None:
            raise ValueError(f"{a.bag}: topic {info['topic']}: none of its {len(frames)} frames has enough finite "
                             "points to map (every frame skipped); check the topic and the sensor's output")
        return fs, frames, info, 1e3 * (time.perf_counter() - t_start)

    fs, frames, info, wall_ms = _interruptible(work, reporter)
    res = fs.last.result
    summary = _summary(res)
    record = res.to_record()
    acc = fs.accumulator
    fused = [fr for fr in frames if fr["status"] != "skipped"]
    totals = [fr["timings_ms"]["total"] for fr in fused]
    record["stream"] = {
        "bag": os.path.abspath(a.bag), "topic": info["topic"], "messages": info["messages"],
        "frames_fused": fs.n_frames, "frames_skipped": len(frames) - len(fused), "frame_numbering": "1-based",
        "bag_reads": 1, "level": a.level,
        "pose": None if a.pose is None else {"position_m": list(a.pose[:3]), "rpy_deg": list(a.pose[3:])},
        "grid": {"origin_m": list(acc.origin_m), "shape": list(acc.shape), "cell_size_m": acc.cell_size_m},
        "wall_ms": round(wall_ms, 3), "frame_ms_median": round(float(sorted(totals)[len(totals) // 2]), 3),
        "frames": frames}
    files, record = write_outputs(res, a.out, figures=not a.no_figures, inputs=[a.bag], command="stream",
                                  record=record)
    for w in record["warnings"]:         # the last frame's, the (static) levelling's among them
        _warn(w)
    if a.json:
        _emit(json.dumps(record, indent=2))
        return _status_code(res)
    ok = sum(fr["status"] == "ok" for fr in frames)
    skipped = len(frames) - len(fused)
    lv = res.level_report
    level = f"\nlevel      {lv['frame']}" if lv is not None and lv.get("mode") != "none" else ""
    _emit(summary + level + f"\nstream     {fs.n_frames} frames of {info['topic']} fused in one read of the bag"
          + (f", {skipped} skipped" if skipped else "")
          + f" ({ok} with a safe site; median {record['stream']['frame_ms_median']:.0f} ms a frame)"
          f"\nwrote {len(files)} files to {os.path.abspath(a.out)}")
    return _status_code(res)


def build_parser() -> argparse.ArgumentParser:
    from .io.geotiff import Z_UNITS
    from .io.registry import FORMATS
    from .level import LEVEL_MODES

    dflt = _defaults()
    p = _Parser(prog=PROG, description="Lidar-based hazard detection and avoidance for planetary landing",
                epilog=EPILOG)
    p.add_argument("--version", action="version", version=f"{PROG} {__version__}")
    _add_common(p)
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)

    d = sub.add_parser("demo", help="the thesis Table 3.1 scenario end to end", epilog=EPILOG)
    d.add_argument("--out", required=True, help="output directory")
    _add_hda_options(d, dflt)
    _add_psafe_options(d, dflt)
    _add_common(d)
    # the demo's terrain is simulated and its rocks known: none that breaks the lander is
    # below the detection limit, so the demo declares it (and prints what auto would say)
    d.set_defaults(func=cmd_demo, rock_abundance=0.0)

    lid = dflt.lidar
    s = sub.add_parser("scan", help="simulate a scanning-lidar measurement of a reference DEM", epilog=EPILOG)
    s.add_argument("dem", help="reference DEM: GeoTIFF, or .npy with --cell-size")
    s.add_argument("--out", required=True, help="points file (.npy, N x 3, m)")
    s.add_argument("--cell-size", type=_num(float, 0), default=None, metavar="M",
                   help="cell size of a .npy DEM, m")
    s.add_argument("--nodata", type=_num(float), default=None, metavar="V",
                   help="declare a stored value as nodata (unknown), e.g. --nodata -9999, beside any the file declares")
    s.add_argument("--altitude", type=_num(float, 0, hi=1e7, hi_open=False), default=lid.altitude_m, metavar="M")
    s.add_argument("--fov", type=_num(float, 0, hi=120), default=math.degrees(lid.fov_rad), metavar="DEG")
    s.add_argument("--samples", type=_num(int, 1), default=lid.samples, metavar="N",
                   help="rays per axis (N x N rays)")
    s.add_argument("--range-noise", type=_num(float, 0, lo_open=False, hi=1e3, hi_open=False),
                   default=lid.range_sigma_m, metavar="M", help="range error, 1 sigma")
    s.add_argument("--angle-noise", type=_num(float, 0, lo_open=False, hi=10, hi_open=False),
                   default=math.degrees(lid.angle_sigma_rad), metavar="DEG", help="mirror-angle error, 1 sigma")
    s.add_argument("--max-cells", type=_num(int, 16, lo_open=False), default=dflt.hda.max_cells, metavar="N",
                   help="refuse DEMs or ray grids larger than this (default %(default)s)")
    s.add_argument("--seed", type=_num(int, 0, lo_open=False), default=0)
    _add_common(s)
    s.set_defaults(func=cmd_scan)

    g = sub.add_parser("designate", help="hazard maps and landing point from points or a DEM", epilog=EPILOG)
    g.add_argument("input", help="point cloud (.npy N x 3, .csv x,y,z, .ply, .pcd, .las/.laz), "
                                 "depth image (.png/.tif with intrinsics), ROS bag, or DEM GeoTIFF")
    g.add_argument("--format", choices=tuple(FORMATS), default=None, help="override the format chosen by extension")
    g.add_argument("--level", choices=LEVEL_MODES, default=None,
                   help="sensor frame to level frame: auto (default for camera data: straight down; "
                        "without --pose a tilted ground plane cannot be told from a slope, so it is kept as "
                        "one and the run warns), none, camera-down, or estimate (declare the dominant plane "
                        "level and level on it)")
    g.add_argument("--ground-threshold", type=_num(float, 1e-6, lo_open=False, hi=1e3, hi_open=False),
                   default=None, metavar="M", help="inlier distance of the ground-plane fit (default 0.01)")
    g.add_argument("--intrinsics", default=None, metavar="FILE",
                   help="depth-camera intrinsics (.json, .yaml or OpenNI .xml)")
    for k in ("fx", "fy", "cx", "cy"):
        g.add_argument(f"--{k}", type=_num(float, -1e6 if k in ("cx", "cy") else 1.0,
                                            lo_open=k in ("cx", "cy"), hi=1e6, hi_open=False),
                       default=None, metavar="PX", help=f"depth-camera {k} in pixels (instead of --intrinsics)")
    g.add_argument("--depth-scale", type=_num(float, 0, hi=1.0, hi_open=False), default=None, metavar="M",
                   help="metres per depth unit (default: the intrinsics', else 0.001); overrides the file's")
    g.add_argument("--pose", type=_pose, default=None, metavar="x,y,z,roll,pitch,yaw",
                   help="sensor pose in the terrain frame (m, degrees; Z-Y-X), for camera data: "
                        "at zero attitude the camera looks straight down, image right = +x")
    g.add_argument("--topic", default=None, help="PointCloud2 topic of a ROS bag")
    g.add_argument("--index", type=int, default=None,
                   help="message index on the topic (default 0; negative counts from the end, -1 = last)")
    g.add_argument("--time-ns", type=int, default=None, metavar="NS",
                   help="take the message nearest this bag time instead")
    g.add_argument("--crs", default=None, metavar="CRS",
                   help="declare the CRS of an input without one (e.g. EPSG:32615); a CRS other than the "
                        "file's own is an error")
    g.add_argument("--z-unit", choices=tuple(sorted(Z_UNITS)), default=None, metavar="UNIT",
                   help="declare the unit of the heights (m, ft, us-ft, ...) when the file does not say")
    g.add_argument("--cell-size", type=_num(float, 0), default=None, metavar="M",
                   help="cell size of a .npy DEM or an ungeoreferenced raster, m")
    g.add_argument("--band", type=_num(int, 1, lo_open=False), default=None, metavar="N",
                   help="the elevation band of a multi-band raster (1-based)")
    g.add_argument("--nodata", type=_num(float), default=None, metavar="V",
                   help="declare a stored value as nodata (unknown), e.g. --nodata -9999, beside any the file declares")
    g.add_argument("--out", required=True, help="output directory")
    g.add_argument("--gsd", type=_num(float, 0), default=None, metavar="M",
                   help="grid spacing, m (default: mean point spacing, or the DEM's)")
    g.add_argument("--max-points", type=_num(int, 16, lo_open=False), default=50_000_000, metavar="N",
                   help="refuse point files declaring more points (default %(default)s)")
    g.add_argument("--sensor-position", type=_floats("x,y,z"), default=None, metavar="X,Y,Z",
                   help="where the sensor was, in the points' frame and units: each return's height error "
                        "then follows its incidence (with --range-sigma, or the range sigma estimated from "
                        "the cloud); a negative first value needs the = form, --sensor-position=-183,50,505")
    g.add_argument("--range-sigma", type=_sigma("range sigma"), default=None,
                   metavar="M", help="range error of the sensor, 1 sigma, m (with --sensor-position)")
    _add_hda_options(g, dflt)
    _add_psafe_options(g, dflt)
    _add_common(g)
    g.set_defaults(func=cmd_designate)

    m = sub.add_parser("montecarlo", help="Monte Carlo campaign of the four strategies (Tables 3.2-3.4)",
                       epilog=EPILOG)
    m.add_argument("--terrain", action="append", metavar="NAME|DEM",
                   help="built-in terrain (steep, rough, lunar-steep, lunar-rough, lunar-smooth; beyond the "
                        "thesis: rock-carpet, rock-carpet-sparse, rock-carpet-dense, rolling) or a GeoTIFF DEM; "
                        "repeatable")
    m.add_argument("--all", action="store_true",
                   help="the five thesis terrains: Tables 3.2-3.4 by the thesis's algorithm (margin none, no "
                        "P(safe)) beside ours, unless --margins, --noise or --min-psafe is given (and the report)")
    m.add_argument("--safe-zone", type=_safe_zone, default=None, metavar="x0,y0,x1,y1",
                   help="safe zone of a DEM file, in its coordinates (m)")
    m.add_argument("--runs", type=_num(int, 1, lo_open=False), default=50)
    m.add_argument("--strategies", type=_strategies, default=None, metavar="all|S,S",
                   help="strategies to compare (default all)")
    m.add_argument("--out", required=True, help="campaign directory")
    m.add_argument("--seed", type=_num(int, 0, lo_open=False), default=0)
    m.add_argument("--workers", type=_num(int, 0, lo_open=False), default=None,
                   help="Dask workers on this machine (default: one per core; 0 = no Dask)")
    m.add_argument("--scheduler", default=None, metavar="tcp://HOST:PORT",
                   help="run on an existing Dask cluster instead")
    m.add_argument("--resume", action="store_true", help="continue an interrupted campaign")
    m.add_argument("--position-sigma", type=_num(float, 0, lo_open=False), default=0.0, metavar="M",
                   help="lander position dispersion, 1 sigma per axis")
    m.add_argument("--attitude-sigma", type=_num(float, 0, lo_open=False, hi=10, hi_open=False), default=0.0,
                   metavar="DEG", help="pointing dispersion, 1 sigma per axis")
    m.add_argument("--distance-form", choices=("inverse", "linear"), default=dflt.hda.distance_form)
    m.add_argument("--margins", type=_margins, default=None, metavar="M,M",
                   help="margin policies to compare on each measurement (auto, none, metres; default "
                        f"{dflt.hda.margin.label}; on the thesis's terrains the thesis's algorithm, margin none "
                        "without P(safe), is run beside it unless --margins, --noise or --min-psafe is given)")
    from .pipeline import NOISE_CHOICES

    m.add_argument("--noise", choices=NOISE_CHOICES, default=None,
                   help="height sigma behind P(safe) (designate --noise); none: no P(safe), the thesis's "
                        "pipeline (default auto)")
    m.add_argument("--off-nadir", type=_num(float, 0, lo_open=False, hi=60), default=math.degrees(lid.off_nadir_rad),
                   metavar="DEG", help="scan from this angle off nadir (the thesis: 0)")
    m.add_argument("--angle-noise", type=_num(float, 0, lo_open=False, hi=10, hi_open=False),
                   default=math.degrees(lid.angle_sigma_rad), metavar="DEG", help="mirror-angle error, 1 sigma")
    m.add_argument("--sensor", choices=("lidar", "beam"), default="lidar",
                   help="the scanner: the thesis's lidar model, or the rosette beam scanner (beam footprint, "
                        "range walk) that P(safe) was not built on (default %(default)s)")
    m.add_argument("--path", choices=("simulator", "cloud"), default=None,
                   help="simulator: the scan's own sampling model reaches the pipeline; cloud: only the points, "
                        "as a user's .npy would (default: simulator for the lidar, cloud for the beam)")
    m.add_argument("--min-psafe", type=_min_psafe, default=None, metavar="auto|none|P",
                   help="the designation's P(safe) threshold (default auto; none: the strategies alone, to "
                        "score P(safe) over its whole range)")
    m.add_argument("--no-progress", action="store_true")
    _add_common(m)
    m.set_defaults(func=cmd_montecarlo)

    e = sub.add_parser("experiment", help="the quadrotor TOF-camera HDA experiment (chapter 4), simulated",
                       epilog=EPILOG)
    e.add_argument("--strategy", type=_strategies, default=_strategy_names(), metavar="all|S,S",
                   help="strategies to fly (default all)")
    e.add_argument("--runs", type=_num(int, 1, lo_open=False), default=1)
    e.add_argument("--seed", type=_num(int, 0, lo_open=False), default=0)
    e.add_argument("--out", required=True, help="output directory")
    _add_common(e)
    e.set_defaults(func=cmd_experiment)

    _add_map_parser(sub)
    _add_descent_parser(sub)
    v = sub.add_parser("view", help="one self-contained HTML page of a result directory: its maps as layers, "
                                    "its sites with P(safe), slope, roughness and distance to hazard",
                       epilog=EPILOG)
    v.add_argument("result_dir", metavar="RESULT_DIR",
                   help="the --out directory of a designate, demo, map, stream, descent or montecarlo run")
    v.add_argument("--out", default=None, metavar="FILE",
                   help="the page, a .html file outside RESULT_DIR (default RESULT_DIR/view.html); "
                        "only an earlier page is replaced")
    _add_common(v)
    v.set_defaults(func=cmd_view)
    _add_stream_parser(sub, dflt)
    w = sub.add_parser("warmup", help="compile the numba kernels of the commands into the cache once "
                                      "(make demo runs it); a second run only checks", epilog=EPILOG)
    w.add_argument("commands", nargs="*", metavar="COMMAND",
                   help=f"the commands to warm up: {', '.join(WARMUP_COMMANDS)} (default: all)")
    w.add_argument("--jobs", type=_num(int, 1, lo_open=False, hi=2, hi_open=False), default=min(2, os.cpu_count() or 1),
                   help="1 or 2 processes that compile at once (default: 2 where there are 2 cores)")
    _add_common(w)
    w.set_defaults(func=cmd_warmup)
    return p


def _show_warning(message, category, filename, lineno, file=None, line=None):
    if category.__name__ == "LunarhdaWarning":   # ours: the same line as the result's own warning
        _warn(str(message))
        return
    _warn(f"{' '.join(str(message).split())} ({category.__name__})")


#: longest error or warning line (a message that quotes a file's bytes must stay readable)
MAX_LINE = 400


def _clip(text: str) -> str:
    return text if len(text) <= MAX_LINE else text[:MAX_LINE - 3] + "..."


def _one_line(exc: BaseException) -> str:
    msg = " ".join(str(exc).split()) or type(exc).__name__
    if isinstance(exc, OSError) and exc.filename and str(exc.filename) not in msg:
        msg = f"{msg}: {exc.filename}"
    return _clip(msg)


def main(argv=None) -> int:
    """Run the command line; returns the exit code (see the module docstring).

    SIGTERM is taken as Ctrl-C is (``Terminated``) while it runs, in the main thread;
    the previous handler is put back on return.
    """
    import signal

    try:
        previous = signal.signal(signal.SIGTERM, _on_sigterm)
    except ValueError:                   # not the main thread: signals are not ours
        previous = None
    try:
        return _main(argv)
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)


def _main(argv) -> int:
    _WARNINGS.clear()
    try:
        from .io.errors import MissingExtraError

        parser = build_parser()
        args = parser.parse_args(argv)
    except SystemExit as exc:  # usage errors (2), --help and --version (0)
        return exc.code if isinstance(exc.code, int) else EXIT_USAGE
    except KeyboardInterrupt as exc:
        return _stopped(exc)
    try:
        debug = bool(getattr(args, "debug", False)) or _env_flag("LUNARHDA_DEBUG")
    except ValueError as exc:
        _err_line(f"error: {exc}")
        return EXIT_USAGE
    try:
        with warnings.catch_warnings():
            if not debug:  # a library's warning is one line like ours, not a source excerpt
                warnings.showwarning = _show_warning
                warnings.simplefilter("ignore", DeprecationWarning)
                warnings.simplefilter("ignore", PendingDeprecationWarning)
            code = args.func(args)
        _flush_warnings()
        return code
    except KeyboardInterrupt as exc:
        _WARNINGS.clear()
        return _stopped(exc)
    except BrokenPipeError:
        _silence_stdout()
        return EXIT_OK
    except UsageError as exc:
        _WARNINGS.clear()
        if debug:
            raise
        sys.stderr.write(f"{PROG}: error: {_one_line(exc)}\n")
        return EXIT_USAGE
    except (ValueError, TypeError, OSError, MissingExtraError) as exc:
        _WARNINGS.clear()
        if debug:
            raise
        if isinstance(exc, OSError):      # a full disk met outside the writers: say so
            from .io.writers import disk_full

            exc = disk_full(exc, exc.filename or getattr(args, "out", None) or ".") or exc
        sys.stderr.write(f"{PROG}: error: {_one_line(exc)}\n")
        return EXIT_ERROR
    except MemoryError:
        _WARNINGS.clear()
        if debug:
            raise
        sys.stderr.write(f"{PROG}: error: out of memory; use a coarser --gsd, a smaller input or a lower "
                         "--max-cells\n")
        return EXIT_ERROR
    except Exception as exc:  # the contract: one line, whatever went wrong
        _WARNINGS.clear()
        if debug:
            raise
        sys.stderr.write(f"{PROG}: internal error: {type(exc).__name__}: {_one_line(exc)} "
                         "(run with --debug for the traceback)\n")
        return EXIT_ERROR


def console_main() -> None:
    """The ``lunarhda`` console script: ``main`` and exit, without waiting for abandoned work."""
    try:
        code = main()
    except KeyboardInterrupt as exc:  # between the interpreter's start and main's own handlers
        code = _stopped(exc)
    if code in (EXIT_INTERRUPTED, EXIT_TERMINATED):
        # the lock of an --out whose work thread is abandoned goes with us (its file too)
        writers = sys.modules.get(f"{__package__}.io.writers")
        if writers is not None:
            writers.OutLock.release_all()
        # a kernel abandoned by Ctrl-C may still run in a daemon thread: do not wait for it
        for stream in (sys.stdout, sys.stderr):
            try:
                if stream is not None:
                    stream.flush()
            except (OSError, ValueError):
                pass
        os._exit(code)
    raise SystemExit(code)


if __name__ == "__main__":  # pragma: no cover
    console_main()
