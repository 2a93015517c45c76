"""The animz command line."""
from __future__ import annotations

import json
import os
import signal
import sys

import click
import numpy as np

from pipeline import __version__
from pipeline.choices import EFFORTS, MODES, PREDICTORS
from pipeline.streams import QUANTIZERS, find_codec
from pipeline.summary import ratio
from stages.errors import AnimzError, FrameNotFoundError, IncompleteFileError, InputError


class AnimzGroup(click.Group):
    """Turns every animz or OS error into one line on stderr and exit code 1."""

    def invoke(self, ctx):
        if hasattr(signal, "SIGXFSZ"):  # a file-size limit must fail the write, not kill us
            signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        try:
            return super().invoke(ctx)
        except AnimzError as exc:
            click.echo(f"animz: error: {exc}", err=True)
            sys.exit(1)
        except OSError as exc:
            name = f"{exc.filename}: " if exc.filename else ""
            click.echo(f"animz: error: {name}{exc.strerror or exc}", err=True)
            sys.exit(1)
        except MemoryError:
            click.echo("animz: error: out of memory", err=True)
            sys.exit(1)
        except click.UsageError as exc:  # one line too, exit 2 as click's own
            name = exc.ctx.command_path if exc.ctx is not None else "animz"
            message = " ".join(exc.format_message().split())
            click.echo(f"animz: error: {message} (see {name} --help)", err=True)
            sys.exit(exc.exit_code)
        except (click.exceptions.Exit, click.exceptions.Abort, click.ClickException, SystemExit):
            raise
        except Exception as exc:  # a bug: still one line, the traceback on request
            if os.environ.get("ANIMZ_DEBUG"):
                raise
            click.echo(f"animz: internal error: {type(exc).__name__}: {exc} "
                       "(set ANIMZ_DEBUG=1 for a traceback, and please report it)", err=True)
            sys.exit(1)


@click.group(cls=AnimzGroup, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="animz")
def main():
    """animz: compress animated USD meshes within an error bound you set.

    Meshes whose points are time-sampled are stored as chunks of frames (one keyframe
    interval each) in an .animz container; any frame can be decoded on its own chunk.
    """
    from pipeline.heap import claim_process
    claim_process()  # this process is ours: the encoder and readers may set the allocator (pipeline/heap.py)


def _bounds(ctx, param, values):
    """--bound NAME=VALUE, checked now: a bad one is a usage error (exit 2)."""
    from stages.attributes import parse_bound
    for text in values:
        try:
            parse_bound(text)
        except AnimzError as exc:
            raise click.BadParameter(str(exc).removeprefix(f"--bound {text!r}: "), param_hint="--bound") from None
    return tuple(values)


def _output_path(path: str, suffixes: tuple) -> str:
    if not path.lower().endswith(suffixes):
        raise click.BadParameter(f"{path}: expected a name ending in {', '.join(suffixes)}", param_hint="-o")
    return path


@main.command()
@click.argument("input_path", metavar="INPUT.usd", type=click.Path(dir_okay=False))
@click.option("-o", "--output", required=True, type=click.Path(dir_okay=False), help="Output .animz file.")
@click.option("--tolerance", type=float, help="Maximum error per vertex, in scene units (Euclidean).")
@click.option("--relative-tolerance", type=float,
              help="Maximum error per vertex, times the bounding-box diagonal of each track's first "
                   "frame. Default 1e-3 when no other bound is given.")
@click.option("--lossless", is_flag=True, help="Decoded points are bit-identical to the input.")
@click.option("--max-interval", default=64, show_default=True, type=int,
              help="Frames per keyframe interval at most; bounds random-access cost and memory. "
                   "Intervals also start at topology changes, and where a cut saves bytes (a frame "
                   "the motion predicts badly, judged by trial compression).")
@click.option("--effort", type=click.Choice(list(EFFORTS)), default="default", show_default=True,
              help="default: each chunk's lattice points chosen within the bound for the predictor a "
                   "quick probe picks (delta or velocity, with parent prediction), zstd level "
                   f"{EFFORTS['default']}. best: every chunk's predictors, layout and points chosen by "
                   f"trial compression, zstd level {EFFORTS['best']} (smallest files: 3-18% smaller than "
                   "default, 11-16x slower on the classic meshes). fast: the probe's plan over the "
                   f"nearest lattice points, zstd level {EFFORTS['fast']} (about 4x faster than default, "
                   "files 1-30% larger at 1e-3). "
                   "With --lossless, default is best (no points to choose). Decoding is as fast "
                   "whichever made the file; all hold the tolerance.")
@click.option("--zstd-level", type=click.IntRange(1, 22),
              help="zstandard level of the residual streams; chunks under 4,096 values are stored at "
                   "19 or more, and the default effort also tries deeper levels on small and large "
                   "payloads and stores small keys at 19 (schemas/FORMAT.md)  "
                   f"[default: the effort's, {EFFORTS['best']} with --effort best, else {EFFORTS['default']}]")
@click.option("--predictor", "predictors", multiple=True, type=click.Choice(list(PREDICTORS)),
              help="Allow only these inter-frame predictors (repeatable). Default: all; each chunk "
                   "uses whichever gives the fewest bytes (affine = the paper's per-segment motion).")
@click.option("--mode", type=click.Choice(list(MODES)), default="bounded", show_default=True,
              help="bounded: every frame within the tolerance. interpolate: the paper's scheme, "
                   "in-between frames rebuilt from keyframes and per-segment affine motion only "
                   "(lossy, no error bound; the tolerance applies to keyframes).")
@click.option("--bound", "bounds", multiple=True, metavar="NAME=VALUE", callback=_bounds,
              help="Bound of the attribute tracks NAME names (attribute name with or without primvars:, "
                   "its path /Prim.attr, or a kind: unit_vector, rotation, vector, position, generic); "
                   "VALUE: an angle (0.5deg) for normals and rotations, a number in the attribute's "
                   "units (velocities: per second), 1e-4rel (times the first frame's range) or lossless. "
                   "Repeatable, the last one naming a track wins. Defaults: normals and rotations "
                   "0.5deg, velocities the position tolerance x timeCodesPerSecond, colours 1/1024, "
                   "widths and extent the position tolerance, other floats 1e-4rel, integers lossless. "
                   "NAME.length (normals.length=1e-3): the length bound of normals that are not unit "
                   "length, a number, rel (times the first frame's longest normal; default 1e-4rel) or "
                   "lossless (stored exactly, as before format 1.2).")
@click.option("--keep-layers", is_flag=True,
              help="Store every layer of the stage (sublayers, references, payloads, value clips) as "
                   "its own record, its time-sampled arrays compressed in the layer's own time; decode "
                   "writes the layer tree back. Default: one flattened, self-contained layer.")
@click.option("--references/--no-references", default=True, show_default=True,
              help="Let a chunk be coded against an earlier chunk's frames where it repeats them (a "
                   "looping cycle longer than --max-interval: its later loops cost next to nothing; "
                   "a frame then decodes with at most one other chunk). --no-references: every "
                   "chunk decodes alone, as format 1.4 wrote them.")
@click.option("--workers", default=1, show_default=True, type=click.IntRange(1, 256),
              help="Threads coding chunks in parallel; the output is byte-identical for any number.")
@click.option("--scheduler", metavar="ADDRESS",
              help="Code the chunks on a Dask cluster (tcp://host:8786); same bytes as locally.")
@click.option("--json", "as_json", is_flag=True, help="Print the summary as JSON.")
@click.option("-q", "--quiet", is_flag=True, help="No progress bar.")
def encode(input_path, output, tolerance, relative_tolerance, lossless, max_interval, effort, zstd_level, predictors,
           mode, bounds, keep_layers, references, workers, scheduler, as_json, quiet):
    """Compress the animated meshes of a USD stage (.usd, .usda, .usdc, .usdz).

    Every vertex of every frame decodes within the tolerance of the original float32 point
    (measured on the float32 values written out). Everything that is not animated points is
    stored as a USD layer inside the container and comes back unchanged on decode.
    """
    from pipeline.encoder import EncodeOptions, encode_file, total_frames
    from pipeline.summary import vertices_text
    from stages.read import UsdMeshReader

    _output_path(output, (".animz",))
    options = EncodeOptions(tolerance=tolerance, relative_tolerance=relative_tolerance,
                            lossless=lossless, max_interval=max_interval, zstd_level=zstd_level,
                            effort=effort, mode=mode, bounds=bounds, keep_layers=keep_layers, references=references,
                            **({"predictors": tuple(predictors)} if predictors else {}))
    if keep_layers:  # a layer that cannot be resolved fails here, before USD warns while composing
        from pipeline.layerset import source_layers
        source_layers(input_path)
    reader = None if keep_layers else UsdMeshReader(input_path)  # handed on: its samples are scanned once
    frames = total_frames(reader or UsdMeshReader(input_path))
    with click.progressbar(length=frames, label="encoding", file=sys.stderr,
                           hidden=quiet or as_json or not sys.stderr.isatty()) as bar:
        summary = encode_file(input_path, output, options, progress=bar.update, workers=workers,
                              scheduler=scheduler, reader=reader)
    report = summary.as_dict()
    if as_json:
        click.echo(json.dumps(report, indent=2))
        return
    click.echo(f"{input_path}: {report['source_bytes']:,} bytes "
               f"({'every layer it depends on' if keep_layers else 'all layers of the composed stage'}) -> "
               f"{output}: {report['output_bytes']:,} bytes ({_times(report['ratio_vs_source'])})")
    click.echo(f"  stored USD layer{'s' if keep_layers else ''} {report['layer_bytes']:,} bytes"
               + (f", packaged files {report['asset_bytes']:,} bytes" if report["asset_bytes"] else "")
               + f"; raw float32 points {report['raw_points_bytes']:,} bytes")
    for t in report["tracks"]:
        bound = "lossless (bit exact)" if t["tolerance"] is None else \
            f"max error {t['max_error']:.3g}, RMS {t['rms_error']:.3g} (interpolate mode: no bound)" \
            if mode == "interpolate" else f"max error {t['max_error']:.3g} <= tolerance {t['tolerance']:.3g} ({t['max_error_over_tolerance']:.3f})"
        click.echo(f"  {t['path']}: {t['frames']} frames, {vertices_text(t['vertex_runs'])}, {t['chunks']} chunks, "
                   f"{t['bytes']:,} bytes ({_bits(t['bits_per_vertex_frame'])}), {bound}")
    if report["attributes"]:
        coded = sum(a["bytes"] for a in report["attributes"])
        click.echo(f"  {len(report['attributes'])} attribute tracks: raw {report['raw_attribute_bytes']:,} bytes -> "
                   f"{coded:,} bytes ({_times(ratio(report['raw_attribute_bytes'], coded))})")
    for a in report["attributes"]:
        key, limit = next(iter(a["bound"].items()))
        bound = "lossless" if key == "lossless" else f"max error {a['max_error']:.3g} <= {key} {limit:.3g}"
        click.echo(f"  {a['path']} ({a['kind']}): {a['frames']} samples, {a['bytes']:,} of {a['raw_bytes']:,} "
                   f"raw bytes, {bound}")
    if report["vertex_frames_per_second"]:
        click.echo(f"  {report['vertex_frames_per_second'] / 1e6:.2f} M vertex-frames/s")


def _times(value) -> str:
    return f"{value:.1f}x" if value else "ratio n/a"


def _bits(value) -> str:
    return f"{value:.3f} bits per vertex per frame" if value else "no vertex frames"


PROJECT_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
data_option = click.option(
    "--data", "data_dir", default=os.path.join(PROJECT_ROOT, "..", "shared", "data"),
    type=click.Path(file_okay=False), help="The shared data folder. Default: ../shared/data beside the project.")


def _parse_range(text):
    if text is None:
        return None, None
    start, sep, stop = text.partition(":")
    if not sep:
        raise click.BadParameter("expected START:END (either side may be empty)", param_hint="--frames")
    try:
        return (float(start) if start else None), (float(stop) if stop else None)
    except ValueError:
        raise click.BadParameter(f"{text!r} is not START:END with numbers", param_hint="--frames") from None


@main.command()
@click.argument("input_path", metavar="IN.animz", type=click.Path(dir_okay=False))
@click.option("-o", "--output", required=True, type=click.Path(dir_okay=False),
              help="Output stage: .usd, .usdc, .usda, or .usdz (a package with the files the "
                   "source's packages carried, such as textures).")
@click.option("--frames", "frame_range", metavar="START:END",
              help="Only time codes START <= t < END (as authored; either side may be empty): every "
                   "time-sampled attribute is cut to the frames in it, and the stage's start and end "
                   "time codes set to them.")
@click.option("--partial", is_flag=True,
              help="An incomplete file (cut while written, or truncated): write the frames of its complete "
                   "chunks, with a warning on stderr. Without it such a file is refused and nothing is written.")
@click.option("-q", "--quiet", is_flag=True, help="No progress bar.")
def decode(input_path, output, frame_range, partial, quiet):
    """Decode an .animz file back to a USD stage with time-sampled points."""
    import warnings

    import pipeline
    from pipeline.decoder import time_span
    from pipeline.packaging import MissingAssetWarning
    from pipeline.usdio import write_decoded_stage

    _output_path(output, (".usd", ".usdc", ".usda", ".usdz"))
    start, stop = _parse_range(frame_range)
    if start is not None and stop is not None and start >= stop:
        raise click.BadParameter(f"{frame_range}: empty range (START must be below END)", param_hint="--frames")
    with pipeline.open(input_path) as reader:
        cut = _incomplete(reader)
        if cut and not partial:
            raise IncompleteFileError(f"{input_path} is incomplete: {cut}; nothing written (--partial writes "
                                      "the frames of its complete chunks)")
        if reader.keep_layers is not None:
            return _decode_tree(reader, output, frame_range, quiet, cut)
        lo, hi = time_span(start, stop)
        all_times = [reader.times(t) for t in reader.tracks]
        total = sum(int(((times >= lo) & (times < hi)).sum()) for times in all_times)
        all_times += [reader.attribute_times(a) for a in reader.attributes]  # xform groups may be all there is
        if frame_range is not None and not any(((times >= lo) & (times < hi)).any() for times in all_times):
            spans = sorted({f"{t[0]:g}..{t[-1]:g}" for t in all_times if t.size})
            raise click.BadParameter(f"{frame_range}: no frame in this range (authored times "
                                     f"{', '.join(spans) or 'none'})", param_hint="--frames")
        with click.progressbar(length=total, label="decoding", file=sys.stderr,
                               hidden=quiet or not sys.stderr.isatty()) as bar, \
                warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", MissingAssetWarning)
            n = write_decoded_stage(reader, output, start, stop, progress=bar.update)
    for warning in caught:   # one line each, after the progress bar
        if issubclass(warning.category, MissingAssetWarning):
            _warn(str(warning.message))
        else:
            warnings.showwarning(warning.message, warning.category, warning.filename, warning.lineno)
    if cut:
        _warn_partial(input_path, cut, output, n, frame_range)
    click.echo(f"{output}: {n} frames in {len(reader.tracks)} track(s)")


def _incomplete(reader):
    """Why ``reader``'s file is incomplete (its first damage), None when it ends with a valid index."""
    if reader.complete:
        return None
    if not reader.damage:
        return "it ends without an index"
    why = reader.damage[0]  # "truncated at byte N (PATH: what ran past the end)": the path is said already
    return why.split(" (", 1)[0] if why.startswith("truncated at byte") else why


def _warn(message: str) -> None:
    click.echo(f"animz: warning: {message}", err=True)


def _warn_partial(input_path, cut: str, output, n: int, frame_range=None, lost=()) -> None:
    """decode --partial's warning: what ``output`` holds of the cut file (and, a keep-layers
    tree, the layers it lacks)."""
    sliced = f" in --frames {frame_range}" if frame_range is not None else ""   # not all the file's
    _warn(f"{input_path} is incomplete: {cut}; {output} holds only the {n} frames{sliced} of its complete chunks"
          + (f" and lacks the layers {', '.join(lost)} it refers to" if lost else ""))


def _decode_tree(reader, output, frame_range, quiet, cut):
    """A keep-layers file: every stored layer written back beside the root (or into one usdz);
    ``cut``: why the file is incomplete (``_incomplete``), None when it is not."""
    from pipeline.layertree import layer_names, missing_layers, write_layer_tree

    if frame_range is not None:
        raise click.BadParameter("a --keep-layers file holds each layer's samples in that layer's own time "
                                 "(layer offsets and value clips map them to the stage's), so a stage time "
                                 "range does not say which samples to cut; decode it whole", param_hint="--frames")
    total = sum(reader.times(t).size for t in reader.tracks)
    with click.progressbar(length=total, label="decoding", file=sys.stderr,
                           hidden=quiet or not sys.stderr.isatty()) as bar:
        n = write_layer_tree(reader, output, progress=bar.update)
    if cut:   # a stage without the layers it lacks composes, silently short
        _warn_partial(reader.path, cut, output, n, lost=missing_layers(reader))
    click.echo(f"{output}: {n} frames in {len(reader.tracks)} track(s), {len(layer_names(reader))} layers")


class NegativeTimeCommand(click.Command):
    """A command whose positional time code may be negative (``frame shot.animz -12``): click
    reads ``-12`` as an unknown option. Such a token, unless it is an option's value or follows
    ``--``, reaches click with a leading space, which is no option and which ``float`` ignores;
    an extra argument is named as typed, without it."""

    def parse_args(self, ctx, args):
        valued = {name for p in self.params if isinstance(p, click.Option) and not p.is_flag for name in p.opts}
        out, padded = [], set()
        for a in args:
            free = "--" not in out and not (out and out[-1] in valued)
            if free and a.startswith("-") and _is_number(a):
                a = f" {a}"
                padded.add(a)
            out.append(a)
        allowed, ctx.allow_extra_args = ctx.allow_extra_args, True  # click's check, but naming what was typed
        try:
            extra = super().parse_args(ctx, out)
        finally:
            ctx.allow_extra_args = allowed
        if extra and not allowed and not ctx.resilient_parsing:
            typed = " ".join(a[1:] if a in padded else a for a in extra)
            ctx.fail(f"Got unexpected extra argument{'s' if len(extra) > 1 else ''} ({typed})")
        return extra


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


@main.command(cls=NegativeTimeCommand)
@click.argument("input_path", metavar="IN.animz", type=click.Path(dir_okay=False))
@click.argument("time", type=float)
@click.option("--track", help="Prim path of the mesh (needed when the file has several).")
@click.option("--attribute", "attribute",
              help="An attribute track instead of the points: /Prim.attr, or its name (with or without "
                   "primvars:) on the --track prim or unique in the file (animz info lists them).")
@click.option("--exact", is_flag=True,
              help="Only authored time codes (default: between them, interpolate as USD does: linear, "
                   "quaternions slerped, integer arrays held; before the first and after the last, hold).")
@click.option("-o", "--output", type=click.Path(dir_okay=False),
              help="Output: .npy (points float32 V x 3; an attribute in its own dtype), .ply, .obj (points "
                   "only) or .usda (the prim at its own path, with the stage's up axis and units; an "
                   "attribute with the prim's points when it is a mesh track).")
@click.option("--json", "as_json", is_flag=True, help="Print the values as JSON instead of writing a file.")
def frame(input_path, time, track, attribute, exact, output, as_json):
    """Decode the frame at USD time code TIME by random access."""
    import pipeline
    from pipeline.export import frame_json, write_attribute_frame, write_frame

    if (output is None) == (not as_json):
        raise click.UsageError("give one of -o FILE and --json")
    if output is not None:
        _output_path(output, (".npy", ".usda") if attribute else (".npy", ".ply", ".obj", ".usda"))
    with pipeline.open(input_path) as reader:
        cut = _incomplete(reader)
        if attribute is None:
            values, what = reader.frame(time, track=track, exact=exact), "points"
            name = track or reader.tracks[0]   # frame() has refused a missing track
            if output:
                write_frame(reader, track, time, values, output)
        else:
            name = path = reader.attribute_path(attribute, track)
            values, what = reader.attribute_frame(time, path, exact=exact), "values"
            if values is None:
                raise FrameNotFoundError(f"{input_path}: attribute {path} has no value at time {time:g} "
                                         f"(a value block)")
            if output:
                write_attribute_frame(reader, path, time, values, output)
    if cut:  # the frame is right; what the file lacks must not pass unsaid (an error alone is one line)
        _warn(f"{input_path} is incomplete: {cut}; only the frames of its complete chunks can be read")
    if as_json:
        click.echo(json.dumps(frame_json(name, time, values)))
    else:
        click.echo(f"{output}: {values.shape[0]} {what} at time {time:g}")


@main.command()
@click.argument("input_path", metavar="IN.animz", type=click.Path(dir_okay=False))
@click.option("--json", "as_json", is_flag=True, help="Print as JSON.")
def info(input_path, as_json):
    """Describe an .animz file: tracks, frames, chunks, sizes, coding parameters."""
    from pipeline.inspect import describe
    from pipeline.summary import vertices_text

    report = describe(input_path)
    if as_json:
        click.echo(json.dumps(report, indent=2))
        return
    click.echo(f"{input_path}: animz format {'.'.join(map(str, report['format_version']))}, "
               f"written by {report['writer']}, {report['bytes']:,} bytes"
               f"{'' if report['complete'] else ' (INCOMPLETE: no valid index; read by scanning)'}")
    click.echo(f"  mode: {json.dumps(report['mode'])}")
    click.echo((f"  stored USD layers ({len(report['layers'])}, kept as layers: {', '.join(report['layers'][:6])}"
                f"{', ...' if len(report['layers']) > 6 else ''}): " if "layers" in report else "  stored USD layer: ")
               + f"{report['layer_bytes']:,} bytes"
               + (f"; packaged files: {', '.join(a['name'] for a in report['assets'])}" if report["assets"] else ""))
    for t in report["tracks"]:
        span = f"times {t['t0']:g}..{t['t1']:g}" if t["frames"] else "none readable"
        click.echo(f"  {t['path']}: {t['frames']} frames ({span}), "
                   f"{vertices_text(t['vertex_runs'])}, {t['chunks']} chunks"
                   + (f" ({t['referencing_chunks']} coded against earlier frames)" if t["referencing_chunks"] else "")
                   + f", {t['bytes']:,} bytes, {_bits(t['bits_per_vertex_frame'])}")
    for a in report["attributes"]:
        lengths = f", length bound {json.dumps(a['length_bound'])}" if "length_bound" in a else ""
        click.echo(f"  {a['path']} ({a['kind']}, {a['type']}, bound {json.dumps(a['bound'])}{lengths}): "
                   f"{a['frames']} samples, "
                   f"{vertices_text(a['value_runs'], 'values')}, {a['chunks']} chunks, {a['bytes']:,} bytes, "
                   f"{a['bits_per_value_frame']:.3f} bits per value per sample")
    for d in report["damage"]:
        click.echo(f"  damage: {d}")


@main.command()
@click.argument("input_path", metavar="IN.animz", type=click.Path(dir_okay=False))
@click.option("--source", type=click.Path(dir_okay=False),
              help="The USD stage it was made from: also check every frame against it (bound, or bit "
                   "exactness for lossless files).")
@click.option("--json", "as_json", is_flag=True, help="Print as JSON.")
def verify(input_path, source, as_json):
    """Check every record's checksum and decode every chunk; list the bad ones. Exit 1 if any."""
    from pipeline.inspect import verify_against_source, verify_file

    report = verify_file(input_path)
    if source:
        against = verify_against_source(input_path, source)
        report["against_source"] = against
        report["bad"] = report["bad"] + against["violations"]
    if as_json:
        click.echo(json.dumps(report, indent=2))
    else:
        for bad in report["bad"]:
            click.echo(f"BAD {bad}")
        click.echo(f"{input_path}: {report['chunks_ok']} chunks ok, {len(report['bad'])} bad"
                   f"{'' if report['complete'] else ', file incomplete'}")
        for t in report.get("against_source", {}).get("tracks", []):
            bound = (f" <= tolerance {t['tolerance']:.4g}" if t["tolerance"] else
                     " (no error bound: an --mode interpolate file)" if t.get("unbounded") else
                     " (kept exactly: no frame has a non-zero bounding box)" if t.get("exact") else "")
            click.echo(f"  {t['path']}: max error against the source {t['max_error']:.4g}{bound}")
        for a in report.get("against_source", {}).get("attributes", []):
            key, limit = next(iter(a["bound"].items()))
            bound = "lossless" if key == "lossless" else f"{key} {limit:.4g}"
            click.echo(f"  {a['path']} ({a['kind']}): max error against the source {a['max_error']:.4g} ({bound})")
    if report["bad"] or not report["complete"]:
        sys.exit(1)


@main.command(name="import")
@click.argument("source", type=click.Path(exists=False))
@click.option("-o", "--output", required=True, type=click.Path(dir_okay=False), help="Output .usdc/.usda/.usd.")
@click.option("--animation", help="glTF: name (or index) of the animation to bake. Default: the first.")
@click.option("--fps", default=30.0, show_default=True, type=float,
              help="Frame rate: glTF baking rate, and timeCodesPerSecond of the stage.")
@click.option("--prim", default="/Animated/Mesh", show_default=True, help="OBJ: prim path of the mesh.")
def import_(source, output, animation, fps, prim):
    """Convert an OBJ sequence (folder or .tar.xz) or a glTF/GLB animation to USD.

    OBJ frames are taken in natural sort order (frame2 before frame10). glTF morph targets
    and linear blend skinning are baked per frame at --fps.
    """
    from pipeline.importers import import_any

    _output_path(output, (".usd", ".usdc", ".usda"))
    report = import_any(source, output, animation=animation, fps=fps, prim=prim)
    click.echo(f"{output}: {report['tracks']} mesh(es), {report['vertices']} vertices, "
               f"{report['faces']} faces, {report['frames']} frames")


@main.command()
@data_option
@click.option("-o", "--output", "out_dir", default="out/paper", show_default=True,
              type=click.Path(file_okay=False), help="Folder for report.md and the figures.")
@click.option("--no-render", is_flag=True, help="Skip the pictures.")
def paper(data_dir, out_dir, no_render):
    """Reproduce the paper's Table 1 (Chicken Crossing, frames 0-10) and its segmentation figures."""
    from pipeline.paper import run_report

    click.echo(run_report(data_dir, out_dir, render=not no_render))


@main.command()
@click.argument("source", metavar="SOURCE.usd", type=click.Path(dir_okay=False))
@click.option("-o", "--output", required=True, type=click.Path(dir_okay=False), help="Output .png.")
@click.option("--track", help="Prim path of the mesh (default: the first animated mesh).")
@click.option("--time", "time_code", type=float, help="Time code to draw (default: the first).")
@click.option("--to", "to_time", type=float,
              help="Motion segmentation: second keyframe (default: 10 frames later, or the last).")
@click.option("--segmentation", type=click.Choice(["motion-8-4", "motion-6-4", "spatial", "topology"]),
              default="motion-8-4", show_default=True)
@click.option("--parts", type=click.IntRange(1, None), help="Number of segments (spatial clusters; motion: merge down to).")
@click.option("--error-from", type=click.Path(dir_okay=False),
              help="An .animz of SOURCE: draw the per-vertex error heat map instead (blue 0, red = tolerance).")
def render(source, output, track, time_code, to_time, segmentation, parts, error_from):
    """Draw a segmentation coloured by segment, or an error heat map, as PNG (software rasteriser, no GPU)."""
    from pipeline import render as rd
    from stages.read import UsdMeshReader

    _output_path(output, (".png",))
    reader = UsdMeshReader(source)
    if not reader.tracks:
        raise AnimzError(f"{source}: no UsdGeom.Mesh with time-sampled points")
    info = next((t for t in reader.tracks if t.path == track), None) if track else reader.tracks[0]
    if info is None:
        raise AnimzError(f"{source}: no animated mesh {track!r}")
    times = list(info.times)

    def authored(t, default: int) -> int:   # another time drew the default one, and said nothing
        if t is None:
            return default
        if t not in times:
            raise FrameNotFoundError(f"{source}: {info.path} has no frame at time {t:g} "
                                     f"(authored times {times[0]:g}..{times[-1]:g}; render draws authored frames)")
        return times.index(t)

    def same_count(a, b, where: str) -> None:
        if a.shape != b.shape:
            raise InputError(f"{source}: {info.path} has {len(a)} points at {times[i]:g} but {len(b)} {where}; "
                             f"they cannot be compared vertex by vertex")

    i = authored(time_code, 0)
    frames = {f.time: f for f in reader.frames(info.path, i, i + 1)}
    first = frames[times[i]]
    if error_from:
        import pipeline as pl
        with pl.open(error_from) as r:
            decoded = r.frame(times[i], track=info.path)
            chunk = next(c for c in r.chunks(info.path) if times[i] in c.times)
        same_count(first.points, decoded, f"in {error_from}")
        step = (find_codec(chunk.ref.meta, QUANTIZERS) or {}).get("step")
        errors = np.linalg.norm(decoded.astype(np.float64) - first.points, axis=1)
        vmax = step * np.sqrt(3) / 2 if step else max(errors.max(), 1e-30)
        rd.render_error(first.points, first.topology, errors, vmax, output)
        click.echo(f"{output}: error heat map at t={times[i]:g}, max {errors.max():.3g}")
        return
    j = authored(to_time, min(i + 10, len(times) - 1))
    second = next(reader.frames(info.path, j, j + 1))
    same_count(first.points, second.points, f"at {times[j]:g} (--to)")
    labels = rd.segment_labels(first.points, second.points, first.topology, segmentation, parts)
    rd.render_segmentation(first.points, first.topology, labels, output)
    click.echo(f"{output}: {int(labels.max()) + 1} segments ({segmentation}) at t={times[i]:g}")


@main.command()
@data_option
@click.option("-o", "--output", "out_dir", default="bench/results", show_default=True,
              type=click.Path(file_okay=False), help="Folder for results.json, results.md and the plots.")
@click.option("--quick", is_flag=True, help="Smoke run: the shipped sample only, one timing run.")
@click.option("--runs", default=3, show_default=True, type=click.IntRange(1, 20),
              help="Timing runs per measurement (the median is reported).")
@click.option("--only", "only", multiple=True, metavar="NAME",
              help="Benchmark only these sequences (repeatable: sample, chicken, horse, cow, dance, samba, "
                   "cesiumman, fox-run, brainstem); the large synthetic case is then skipped.")
@click.option("--long", "long_case", is_flag=True,
              help="Add BrainStem (1047 frames x 34k vertices) at 1e-3 only, no lossless rows: about "
                   "20 minutes more on 2 cores (zstd 19 over 0.4 GB, for the peers too).")
def bench(data_dir, out_dir, quick, runs, only, long_case):
    """Measure animz and its peers side by side: size, error, speed (JSON, Markdown, PNG).

    The full run (no options) takes about 15 minutes on 2 cores; --quick is the smoke run
    that make test uses.
    """
    from pipeline.bench import CLASSIC, GLTF, run

    known = {"sample", *CLASSIC, *GLTF}
    unknown = sorted(set(only) - known)
    if unknown:
        raise click.BadParameter(f"unknown sequence {', '.join(unknown)} (known: {', '.join(sorted(known))})",
                                 param_hint="--only")
    sample = os.path.join(PROJECT_ROOT, "samples", "walker.usdc")
    _, text = run(data_dir, out_dir, quick=quick, sample=sample, runs=runs,
                  progress=lambda m: click.echo(m, err=True), only=set(only), long_case=long_case)
    click.echo(text)


@main.command()
@click.argument("src", type=click.Path(exists=False))
@click.argument("dst", type=click.Path(file_okay=False))
@click.option("--config", "config_path", type=click.Path(dir_okay=False),
              help="Run config (JSON or TOML, schemas/run-config.schema.json); options below override it.")
@click.option("--tolerance", type=float, help="Absolute tolerance (scene units).")
@click.option("--relative-tolerance", type=float, help="Tolerance times each track's first-frame bbox diagonal.")
@click.option("--lossless", is_flag=True, default=None, help="Bit-exact.")
@click.option("--effort", type=click.Choice(list(EFFORTS)), help="Encoding effort (see animz encode).")
@click.option("--workers", type=click.IntRange(1, 1024), help="Local worker processes (default: all cores).")
@click.option("--other", type=click.Choice(["copy", "skip"]), help="Files that are not animated USD (default: skip).")
@click.option("--scheduler", metavar="ADDRESS", help="Send the work to a Dask cluster (tcp://host:8786).")
@click.option("--json", "as_json", is_flag=True, help="Print this run's manifest records as JSON.")
def batch(src, dst, config_path, tolerance, relative_tolerance, lossless, effort, workers, other, scheduler, as_json):
    """Encode every animated USD stage under SRC (a folder, or a text file listing files) into
    the same relative path under DST with .animz. Writes DST/manifest.jsonl; a rerun skips
    files whose output is complete and whose source and config are unchanged."""
    from pipeline.batch import OPTION_KEYS, load_config, run_batch, walk_sources

    config = load_config(config_path)
    for key, value in (("tolerance", tolerance), ("relative_tolerance", relative_tolerance), ("lossless", lossless)):
        if value is not None:
            config = {k: v for k, v in config.items() if k not in ("tolerance", "relative_tolerance", "lossless")}
            config[key] = value
    if effort is not None:
        config["effort"] = effort
    options = {k: (tuple(v) if k == "predictors" else v) for k, v in config.items() if k in OPTION_KEYS}
    workers = workers or config.get("workers") or os.cpu_count() or 1
    other = other or config.get("other", "skip")
    total = len(walk_sources(src))
    with click.progressbar(length=total, label="files", file=sys.stderr,
                           hidden=as_json or not sys.stderr.isatty()) as bar:
        records = run_batch(src, dst, options, workers=workers, other=other, scheduler=scheduler,
                            progress=bar.update)
    if as_json:
        click.echo(json.dumps(records, indent=1))
        return
    counts = {}
    for r in records:
        counts[r["status"]] = counts.get(r["status"], 0) + 1
    src_bytes = sum(r["source_bytes"] for r in records if r["status"] == "encoded")
    out_bytes = sum(r["output_bytes"] or 0 for r in records if r["status"] == "encoded")
    for r in records:
        if r["status"] == "failed":
            click.echo(f"FAILED {r['source']}: {r['error']}", err=True)
    click.echo(f"{len(records)} files: " + ", ".join(f"{n} {k}" for k, n in sorted(counts.items())) +
               (f"; encoded {src_bytes:,} -> {out_bytes:,} bytes ({src_bytes / out_bytes:.1f}x)" if out_bytes else ""))


@main.command()
@click.argument("input_path", metavar="FILE.animz", type=click.Path(dir_okay=False))
@click.option("--source", type=click.Path(dir_okay=False),
              help="The USD stage it was made from: enables the per-vertex error heat map.")
@click.option("--host", default="127.0.0.1", show_default=True, help="Address to listen on.")
@click.option("--port", default=8642, show_default=True, type=click.IntRange(0, 65535),
              help="Port to listen on (0: any free port).")
@click.option("--cache-mb", default=512, show_default=True, type=click.IntRange(1, 1 << 20),
              help="Memory for decoded chunks (at least the last one is always kept).")
def view(input_path, source, host, port, cache_mb):
    """Play and scrub an .animz file in the browser: a local server, one WebGL page.

    Frames are decoded on demand by time code, one chunk at a time; the page plays at the
    stage's timeCodesPerSecond and colours by segment or, with --source, by error.
    """
    from pipeline.viewer import ArchiveView, ViewerServer

    archive = ArchiveView(input_path, source=source, cache_mb=cache_mb)
    try:
        server = ViewerServer(archive, host, port)
        try:
            click.echo(f"animz view: {input_path} at {server.url}  (Ctrl-C to stop)")
            sys.stdout.flush()  # the URL must reach a pipe before the server blocks
            server.serve_forever()
        except KeyboardInterrupt:
            pass
        finally:
            server.server_close()
    finally:
        archive.close()


if __name__ == "__main__":
    main()
