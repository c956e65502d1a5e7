"""The ``export`` command: a batch result file (JSON lines) to a GIS line layer."""

from __future__ import annotations

from collections import Counter
from pathlib import Path as FsPath
from typing import Optional

import typer

from ..errors import ResultFileError
from .common import RESOLUTION_OPT, app, check_output, friendly


@app.command()
@friendly
def export(
    results: FsPath = typer.Argument(..., help="Result file of adp-ti batch (JSON lines)."),
    out: FsPath = typer.Option(..., "--out", help="Layer to write: .gpkg (GeoPackage, in the "
                               "terrain's CRS and units) or .geojson (WGS 84 lon/lat)."),
    terrain: Optional[str] = typer.Option(None, "--terrain", help="The terrain the batch ran on "
                                          "(FILE or scene:...): its CRS and units place the paths; "
                                          "checked against the file's manifest. Without it: a "
                                          "GeoPackage without CRS, in metres (GeoJSON is refused)."),
    resolution: float = RESOLUTION_OPT,
):
    """Write the paths of a batch result file as a line layer: one feature per query
    (id, status, error_code, message, cost, length_m, reverse_length_m, expansions,
    time_s, epsilon); queries without a path (failures, or --no-poses records) get a
    null geometry."""
    from ..batch.records import read_manifest, read_records, terrain_fingerprint
    from ..io.geo import check_layer_target, record_features, write_path_layer

    check_output(out, "--out", (".gpkg", ".geojson"))
    kind = check_layer_target(out, None, "--out")
    if not results.exists():
        raise ResultFileError(f"result file not found: {results}; give the --out of an adp-ti batch run")
    manifest = read_manifest(results)  # not ours (or a directory, a device): one line
    if manifest is None:
        raise ResultFileError(f"{results} is empty: no batch has written to it yet")
    if kind == "geojson" and terrain is None:
        raise ResultFileError(f"--out {out.name}: GeoJSON is WGS 84 longitude/latitude; give the "
                              "--terrain the batch ran on (its CRS places the paths), or write .gpkg")
    t = None
    if terrain is not None:
        from ..io.specs import load_terrain_spec

        t = load_terrain_spec(terrain, resolution)
        want = manifest.get("terrain")
        if want and terrain_fingerprint(t) != want:
            raise ResultFileError(f"{results} was planned on another terrain than {terrain} (fingerprint "
                                  f"{str(want)[:8]}, this one {terrain_fingerprint(t)[:8]}); give the "
                                  "--terrain (and --resolution) the batch ran with")
        check_layer_target(out, t, "--out")
    records = read_records(results)
    if not records:
        raise ResultFileError(f"{results} holds a manifest but no results yet; run the batch first")
    note = lambda text: typer.echo(f"note: {text}", err=True)  # noqa: E731
    import warnings

    from ..io.geo import GeoWarning

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", GeoWarning)
        features = record_features(records)
    for w in caught:
        note(str(w.message))
    write_path_layer(out, features, t, option="--out", note=note)
    status = Counter(f.props["status"] for f in features)
    drawn = sum(f.poses is not None for f in features)
    typer.echo(f"{len(features)} queries: {drawn} paths drawn, {len(features) - drawn} without a path"
               + ("" if len(status) == 1 and "SUCCESS" in status else
                  " (" + ", ".join(f"{c} {n}" for c, n in status.most_common()) + ")"))
    typer.echo(f"wrote {out}")
