"""Property-based fuzzing of the command line, with hypothesis.

Inputs: random scene files (every key of :class:`simgi.config.SceneConfig`, with values of any type, in and out
of range, plus unknown keys and raw garbage) and random ``--set`` overrides; random damage to a small rendered
dataset (flipped bytes, truncation, appended bytes, deleted files and folders, symlinks out of the dataset,
manifest and camera.json values replaced by random JSON).

Commands: ``simgi render`` (on the exact analytic plane scene of :mod:`simgi.dataset.analytic`, so the scene
validation, the writer and the output checks run, but not Mitsuba), ``simgi trajectory`` and ``simgi mesh``
(the real geometry, at a coarse ``anatomy.resolution_mm``), ``simgi verify``, ``simgi export`` and
``recon preprocess``.

Property of every case: exit 0 with a valid result, or exit 2 with exactly one ``error:`` line (``simgi verify``
may also exit 1 with its list of problems); never an exception escaping the CLI (a traceback), never a file
written or deleted outside ``-o`` (the inputs are compared byte for byte), never a changed input.

Permissions: the tests run as root here, and root reads files whatever their mode, so permission damage cannot
be provoked; the ``chmod`` damage is applied only when not root (the case is then reported as skipped in
:data:`STATS`). OS errors are covered by tests/test_reliability.py with injected ``PermissionError``.

Budgets: the default suite runs a few dozen cases per test (the whole file in about 15 s on 2 cores);
``make test-slow`` (``-m slow``) runs the same properties with :data:`SLOW_EXAMPLES` cases per test, at least
2,000 in all. Set ``FUZZ_STATS=path`` to append per-test case counts (JSON lines).
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import math
import os
import shutil
import tempfile
import typing
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from simgi.cli import main as simgi_main
from simgi.commands import render as render_cmd
from simgi.config import SceneConfig
from simgi.dataset import analytic

IS_ROOT = hasattr(os, "geteuid") and os.geteuid() == 0
#: Cases per test in the default suite (6 tests: about 200 cases, about 15 s here).
FAST_EXAMPLES = 40
#: Cases per test under ``-m slow`` (6 tests: 2,400 cases).
SLOW_EXAMPLES = 400
#: Counts of the cases run, per test (written to $FUZZ_STATS when set).
STATS: dict[str, dict[str, int]] = {}

_COMMON = dict(deadline=None, database=None,
               suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow,
                                      HealthCheck.data_too_large, HealthCheck.filter_too_much])
#: The default suite draws the same cases on every run (the ``suite`` profile of tests/conftest.py: a CI
#: failure reproduces); ``-m slow`` draws new ones.
FAST = settings(max_examples=FAST_EXAMPLES, **_COMMON)
SLOW = settings(max_examples=SLOW_EXAMPLES, derandomize=False, **_COMMON)


# ---- the property ---------------------------------------------------------------------------------------------
def snapshot(root: Path, skip: Path | None = None) -> dict[str, object]:
    """Every entry under ``root`` except ``skip`` (relative path -> bytes, symlink target or 'dir')."""
    out: dict[str, object] = {}
    for dirpath, dirnames, filenames in os.walk(root, followlinks=False):
        d = Path(dirpath)
        if skip is not None and (d == skip or skip in d.parents):
            dirnames[:] = []
            continue
        for name in dirnames + filenames:
            p = d / name
            if skip is not None and p == skip:
                continue
            rel = p.relative_to(root).as_posix()
            if p.is_symlink():
                out[rel] = ("link", os.readlink(p))
            elif p.is_dir():
                out[rel] = "dir"
            else:
                try:
                    out[rel] = p.read_bytes()
                except OSError as e:  # an unreadable file (non-root chmod damage): its mode is what we keep
                    out[rel] = ("unreadable", e.errno, p.stat().st_mode)
    return out


def count(test: str, what: str) -> None:
    s = STATS.setdefault(test, {})
    s[what] = s.get(what, 0) + 1
    path = os.environ.get("FUZZ_STATS")
    if path and what.startswith("exit") or what == "tracebacks":
        with open(path, "a", encoding="utf-8") as f:
            f.write(json.dumps({"test": test, **s}) + "\n")


def run_case(test: str, cli, argv: list[str], ws: Path, out: Path, capsys, *, check_ok=None,
             allow_problems: bool = False) -> int:
    """Run one CLI case in workspace ``ws`` and assert the property; return the exit status.

    Parameters
    ----------
    test : str
        Name for :data:`STATS`.
    cli : callable
        ``simgi.cli.main`` or ``recon.cli.main``.
    argv : list of str
        The arguments.
    ws : Path
        The workspace (the current folder during the case); everything in it but ``out`` is an input.
    out : Path
        The ``-o`` path (may be absent afterwards).
    capsys : pytest's capture fixture.
    check_ok : callable or None
        ``check_ok()`` asserts the result is valid when the exit status is 0.
    allow_problems : bool
        Exit 1 with a ``FAILED`` line is a valid result (``simgi verify``).
    """
    count(test, "cases")
    before = snapshot(ws, out)
    capsys.readouterr()
    try:
        with contextlib.chdir(ws):
            rc = cli(argv)
    except SystemExit as e:  # argparse usage errors
        rc = e.code
    except BaseException as e:  # noqa: BLE001 - the very thing the property forbids
        count(test, "tracebacks")
        raise AssertionError(f"traceback from {argv}: {type(e).__name__}: {e}") from e
    cap = capsys.readouterr()
    assert "Traceback" not in cap.err + cap.out, (argv, cap.err)
    if rc == 2:
        lines = [ln for ln in cap.err.splitlines() if "error:" in ln]
        assert len(lines) == 1, (argv, cap.err)
    elif rc == 1 and allow_problems:
        assert "FAILED" in cap.out, (argv, cap.out)
    else:
        assert rc == 0, (argv, rc, cap.err)
        if check_ok is not None:
            check_ok()
    assert snapshot(ws, out) == before, f"{argv}: an input changed or a file appeared outside -o"
    count(test, f"exit {rc}")
    return rc


@contextlib.contextmanager
def workspace():
    with tempfile.TemporaryDirectory(prefix="fuzz-") as d:
        yield Path(d)


# ---- scene files and --set values -----------------------------------------------------------------------------
def _scene_keys() -> list[tuple[str, typing.Any]]:
    """(dotted key, annotated type) of every scene key."""
    out = []

    def walk(cls, prefix):
        hints = typing.get_type_hints(cls)
        for f in dataclasses.fields(cls):
            if f.name == "source":
                continue
            tp = hints[f.name]
            if dataclasses.is_dataclass(tp):
                walk(tp, f"{prefix}{f.name}.")
            else:
                out.append((prefix + f.name, tp))

    walk(SceneConfig, "")
    return out


SCENE_KEYS = _scene_keys()


def _defaults() -> dict[str, object]:
    def flat(d, prefix=""):
        for k, v in d.items():
            if isinstance(v, dict):
                yield from flat(v, f"{prefix}{k}.")
            else:
                yield prefix + k, list(v) if isinstance(v, tuple) else v

    return dict(flat(SceneConfig().to_dict()))


#: Every scene key's default (a valid value), so that half the generated keys are valid.
DEFAULTS = _defaults()
_SCALARS = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True), st.floats(-10, 100), st.integers(-10, 100),
    st.integers(-(2 ** 63), 2 ** 63 - 1), st.booleans(), st.sampled_from(["naneye", "open", "mesh", "production",
                                                                        "stomach", "wall", "", "../x", "/etc/passwd"]),
    st.text(max_size=8))
_VALUES = st.one_of(_SCALARS, st.lists(st.one_of(st.floats(-1e7, 1e7), st.floats(0, 2), st.integers(-5, 5)),
                                       max_size=4))


def toml_value(v) -> str:
    """A value as TOML (nan and inf included; strings as basic strings)."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf") if math.isinf(v) else repr(v)
    if isinstance(v, str):
        return json.dumps(v)  # JSON's escapes are TOML basic-string escapes (ensure_ascii: \\uXXXX only)
    return "[" + ", ".join(toml_value(x) for x in v) + "]"


@st.composite
def scene_text(draw) -> str:
    """A scene TOML: random keys of the schema with random values, sometimes an unknown key or raw garbage."""
    if draw(st.integers(0, 19)) == 0:
        return draw(st.text(max_size=60))
    chosen = draw(st.lists(st.sampled_from(SCENE_KEYS), max_size=6, unique_by=lambda kv: kv[0]))
    if draw(st.booleans()):
        chosen.append((draw(st.sampled_from(["anatomy.colour", "render.spp_", "trajectory", "zzz"])), None))
    top, sections = [], {}
    for key, _ in chosen:
        *sec, name = key.split(".")
        value = DEFAULTS.get(key) if key in DEFAULTS and draw(st.booleans()) else draw(_VALUES)  # half valid
        line = f"{name} = {toml_value(value)}"
        (sections.setdefault(".".join(sec), []) if sec else top).append(line)
    return "\n".join(top + [f"[{s}]\n" + "\n".join(lines) for s, lines in sections.items()]) + "\n"


@st.composite
def set_args(draw) -> list[str]:
    """Random ``--set key=value`` arguments (known or unknown keys, TOML or bare values)."""
    out = []
    for _ in range(draw(st.integers(0, 3))):
        key = draw(st.one_of(st.sampled_from([k for k, _ in SCENE_KEYS]), st.text(max_size=12)))
        raw = draw(st.one_of(_VALUES.map(toml_value), st.text(max_size=12)))
        out += ["--set", f"{key}={raw}"]
    return out


def _fine_geometry() -> list[str]:
    """Appended last (so it wins): a coarse mesh keeps each geometry case to a fraction of a second."""
    return ["--set", "anatomy.resolution_mm=8", "--set", "anatomy.kind=stomach"]


def _scene_case(test: str, data, capsys, command: str) -> None:
    from simgi.poses import read_tum

    with workspace() as ws:
        (ws / "in").mkdir()
        scene = ws / "in" / "scene.toml"
        scene.write_text(data.draw(scene_text(), label="scene"), encoding="utf-8")
        sets = data.draw(set_args(), label="--set")
        if command == "render":
            out = ws / "out"
            frames = data.draw(st.sampled_from(["1", "2", "3", "1", "2", "0", "-1", "x", "2000001"]), label="frames")
            argv = ["render", str(scene), "-o", str(out), "--frames", frames, "-q", *sets]

            def ok():
                from simgi.dataset import verify

                assert verify(out) == []
        elif command == "trajectory":
            out = ws / "out" / "poses.txt"
            frames = data.draw(st.sampled_from(["1", "3", "0", "-2", "x"]), label="frames")
            argv = ["trajectory", str(scene), "-o", str(out), "--frames", frames, "-q", *sets, *_fine_geometry()]

            def ok():
                times, poses = read_tum(out)
                assert len(times) == int(frames) and poses.shape == (int(frames), 4, 4)
        else:
            out = ws / "out" / data.draw(st.sampled_from(["m.ply", "m.obj", "m.stl", "m.txt"]), label="name")
            t = data.draw(st.sampled_from([[], ["--time", "0.5"], ["--time", "nan"], ["--time", "-1"]]))
            argv = ["mesh", str(scene), "-o", str(out), "-q", *t, *sets, *_fine_geometry()]

            def ok():
                import trimesh

                m = trimesh.load(out, process=False)
                assert len(m.faces) > 0
        run_case(test, simgi_main, argv, ws, ws / "out", capsys, check_ok=ok)


@pytest.fixture()
def analytic_render(monkeypatch):
    sf, rf = analytic.factories()
    monkeypatch.setattr(render_cmd, "SEQUENCE_FACTORY", sf)
    monkeypatch.setattr(render_cmd, "RENDERER_FACTORY", rf)


@FAST
@given(data=st.data())
def test_fuzz_render_scene_files_and_set_values(data, capsys, analytic_render):
    _scene_case("render", data, capsys, "render")


@FAST
@given(data=st.data())
def test_fuzz_trajectory_scene_files_and_set_values(data, capsys):
    _scene_case("trajectory", data, capsys, "trajectory")


@FAST
@given(data=st.data())
def test_fuzz_mesh_scene_files_and_set_values(data, capsys):
    _scene_case("mesh", data, capsys, "mesh")


# ---- damaged datasets -----------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def base_dataset(tmp_path_factory) -> Path:
    """A complete 3-frame analytic dataset (40x30, per-frame meshes): the thing the damage is done to."""
    from tests.conftest import analytic_moving_dataset

    return analytic_moving_dataset(tmp_path_factory.mktemp("fuzzbase") / "ds", seed=3)


_JSON = st.recursive(st.one_of(st.none(), st.booleans(), st.integers(-(2 ** 70), 2 ** 70),
                               st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=6),
                               st.sampled_from(["../outside.bin", "/etc/hostname", "rgb/../../x", "done"])),
                     lambda c: st.lists(c, max_size=4) | st.dictionaries(st.text(max_size=4), c, max_size=3),
                     max_leaves=6)
_CAMERA_KEYS = ["width", "height", "K", "dist", "bit_depth", "fps", "pixel_size_um", "name", "vignetting",
                "vignetting.coeffs", "response.gamma", "response.gain", "noise.full_well_e", "lights.positions_mm",
                "lights"]
_MANIFEST_KEYS = ["n_frames", "frames", "files", "frame_kinds", "format_version", "depth_scale_mm", "complete",
                  "config", "frames.0.time_s", "frames.1.files", "frames.2.status", "files.rgb/000000.png",
                  "files.../outside.bin", "width"]


def _set_path(d, dotted: str, value) -> None:
    node = d
    parts = dotted.split(".") if not dotted.startswith("files.") else ["files", dotted[6:]]
    for p in parts[:-1]:
        if isinstance(node, list):
            node = node[int(p)] if p.isdigit() and int(p) < len(node) else None
        elif isinstance(node, dict):
            node = node.setdefault(p, {}) if not isinstance(node.get(p), (list, dict)) else node[p]
        if not isinstance(node, (dict, list)):
            return
    last = parts[-1]
    if isinstance(node, dict):
        node[last] = value
    elif isinstance(node, list) and last.isdigit() and int(last) < len(node):
        node[int(last)] = value


@st.composite
def damage(draw, root: Path, outside: Path) -> list[str]:
    """Apply 1-3 random damages to the dataset at ``root``; return their descriptions."""
    from simgi.dataset import format as fmt

    done = []
    files = sorted(p.relative_to(root).as_posix() for p in root.rglob("*") if p.is_file())
    for _ in range(draw(st.integers(0, 3))):
        op = draw(st.sampled_from(["flip", "truncate", "append", "delete", "rmdir", "link_file", "link_dir",
                                   "manifest", "camera", "camera", "chmod"]))
        rel = draw(st.sampled_from(files))
        p = root / rel
        if not p.is_file() or p.is_symlink():
            continue
        if op == "flip":
            b = bytearray(p.read_bytes())
            if b:
                i = draw(st.integers(0, len(b) - 1))
                b[i] ^= draw(st.integers(1, 255))
                p.write_bytes(bytes(b))
        elif op == "truncate":
            b = p.read_bytes()
            p.write_bytes(b[: draw(st.integers(0, max(0, len(b) - 1)))])
        elif op == "append":
            p.write_bytes(p.read_bytes() + draw(st.binary(min_size=1, max_size=16)))
        elif op == "delete":
            p.unlink()
        elif op == "rmdir":
            d = root / draw(st.sampled_from(["rgb", "depth", "mesh", "normal"]))
            if d.is_dir() and not d.is_symlink():
                shutil.rmtree(d)
        elif op == "link_file":
            p.unlink()
            p.symlink_to(outside / "outside.bin")
        elif op == "link_dir":
            d = root / draw(st.sampled_from(["rgb", "depth", "specular"]))
            if d.is_dir() and not d.is_symlink():
                target = outside / f"moved_{d.name}"
                if not target.exists():
                    shutil.move(d, target)
                    d.symlink_to(target, target_is_directory=True)
        elif op in ("manifest", "camera"):
            name = "manifest.json" if op == "manifest" else "camera.json"
            q = root / name
            if not q.is_file() or q.is_symlink():
                continue
            try:
                d = json.loads(q.read_text())
            except ValueError:
                continue
            key = draw(st.sampled_from(_MANIFEST_KEYS if op == "manifest" else _CAMERA_KEYS))
            _set_path(d, key, draw(_JSON))
            q.write_text(json.dumps(d))
            if op == "camera" and draw(st.booleans()):  # keep the checksum right: only the meaning is wrong
                try:
                    m = json.loads((root / "manifest.json").read_text())
                except (OSError, ValueError):  # deleted or damaged by an earlier step
                    m = None
                if isinstance(m, dict) and isinstance(m.get("files"), dict):
                    m["files"]["camera.json"] = fmt.sha256(q.read_bytes())
                    (root / "manifest.json").write_text(json.dumps(m))
        elif op == "chmod":
            if IS_ROOT:
                count("permissions", "skipped (root ignores modes)")
                continue
            p.chmod(0)  # pragma: no cover - only when not root
        done.append(f"{op} {rel}")
    return done


def _dataset_case(test: str, data, capsys, base: Path, command: str) -> None:
    from recon.cli import main as recon_main

    with workspace() as ws:
        (ws / "in").mkdir()
        outside = ws / "in" / "outside"
        outside.mkdir()
        (outside / "outside.bin").write_bytes(b"not part of the dataset\n")
        ds = Path(shutil.copytree(base, ws / "in" / "ds", symlinks=True))
        data.draw(damage(ds, outside), label="damage")
        out = ws / "out"
        if command == "verify":
            flags = data.draw(st.sampled_from([[], ["--fast"], ["--no-checksums"], ["--allow-incomplete"]]))
            run_case(test, simgi_main, ["verify", str(ds), *flags], ws, out, capsys, allow_problems=True)
        elif command == "export":
            to = data.draw(st.sampled_from(["tum", "colmap", "nerfstudio"]))
            run_case(test, simgi_main, ["export", str(ds), "--to", to, "-o", str(out), "-q"], ws, out, capsys,
                     check_ok=lambda: _check_export(out))
        else:
            run_case(test, recon_main, ["preprocess", str(ds), "-o", str(out), "-q"], ws, out, capsys,
                     check_ok=lambda: _check_preprocess(out))


def _check_export(out: Path) -> None:
    files = [p for p in out.rglob("*") if p.is_file()]
    assert files
    for p in files:
        text = p.read_text(encoding="utf-8")
        assert "nan" not in text.lower().replace("nanoseconds", ""), p


def _check_preprocess(out: Path) -> None:
    def no_constants(c):
        raise AssertionError(f"metrics.json is not strict JSON ({c})")

    m = json.loads((out / "metrics.json").read_text(), parse_constant=no_constants)
    assert m["frames"] >= 1 and len(list((out / "frames").glob("*.png"))) == m["frames"]


@FAST
@given(data=st.data())
def test_fuzz_verify_damaged_datasets(data, capsys, base_dataset):
    _dataset_case("verify", data, capsys, base_dataset, "verify")


@FAST
@given(data=st.data())
def test_fuzz_export_damaged_datasets(data, capsys, base_dataset):
    _dataset_case("export", data, capsys, base_dataset, "export")


@settings(max_examples=FAST_EXAMPLES // 2, **_COMMON)
@given(data=st.data())
def test_fuzz_recon_preprocess_damaged_datasets(data, capsys, base_dataset):
    _dataset_case("preprocess", data, capsys, base_dataset, "preprocess")


# ---- the large budget (make test-slow) ------------------------------------------------------------------------
@pytest.mark.slow
@pytest.mark.parametrize("command", ["render", "trajectory", "mesh"])
def test_fuzz_scene_files_large_budget(command, capsys, monkeypatch):
    sf, rf = analytic.factories()
    monkeypatch.setattr(render_cmd, "SEQUENCE_FACTORY", sf)
    monkeypatch.setattr(render_cmd, "RENDERER_FACTORY", rf)
    SLOW(given(data=st.data())(lambda data: _scene_case(f"{command} (slow)", data, capsys, command)))()


@pytest.mark.slow
@pytest.mark.parametrize("command", ["verify", "export", "preprocess"])
def test_fuzz_damaged_datasets_large_budget(command, capsys, base_dataset):
    SLOW(given(data=st.data())(lambda data: _dataset_case(f"{command} (slow)", data, capsys, base_dataset,
                                                          command)))()
