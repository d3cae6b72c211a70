"""The yarn layout on real models (``-m models``)."""

import pytest


def _laid_out(path, out, **options):
    """The yarn stage's layout (no separation pass) of the model at ``path`` at 4,000 stitches, with the
    yarn benchmark's diameter (the default profile's ratio to the stitch size); ``options`` for
    YarnOptions. The stitch mesh is made once per ``out``."""
    from knitfab.stitchmesh import stitchmesh_from_json
    from knitfab.yarn.relax import edge_length_stats
    from knitfab.yarn.stage import YarnOptions, yarn_curves
    from pipeline.config import RunConfig
    from pipeline.loading import load_mesh
    from pipeline.runner import run

    if not (out / "stitchmesh.json").exists():
        run(RunConfig(input_path=path, output_dir=out, until="stitchmesh", stitches=4000))
    sm = stitchmesh_from_json(out / "stitchmesh.json")
    diameter = 2.0 / 9.6 * edge_length_stats(sm)["mean"]
    return yarn_curves(sm, load_mesh(path).mesh, YarnOptions(diameter=diameter, separate=False, **options),
                       strict=False)


@pytest.mark.models
def test_the_horse_knits_where_stitches_lie_across_its_thin_parts(models_dir, tmp_path):
    # at 4,000 stitches two knits of the horse lie across a thin part, where the model's normals at their
    # corners are 62 to 123 degrees from the stitch's own: with depth along the model's normals alone
    # their legs miss the loop below in every round of local smoothing (docs/yarn.md, "The stage");
    # the stitch mesh's normals at those corners catch every loop
    topology = _laid_out(models_dir / "horse_quad.obj", tmp_path).stats["topology"]
    assert topology["ok"], topology["attempts"]


@pytest.mark.models
def test_the_elephant_knits_once_the_relaxation_may_unfold_its_folded_faces(models_dir, tmp_path):
    # at 4,000 stitches the subdivision leaves 8 of the elephant's faces turned against the surface, and
    # a decrease among them misses a loop. The relaxation's guard took back every move that turned a face
    # over, the unfolding ones too, and the fold stayed in every layout; it now takes back only moves that
    # turn a face against the surface
    result = _laid_out(models_dir / "elephant.obj", tmp_path)
    folded = result.stats["relaxation"]["folded"]
    assert folded["after"] < folded["before"]
    assert result.stats["topology"]["ok"], result.stats["topology"]["attempts"]


@pytest.mark.models
def test_plane_holes_knits_once_the_stitches_the_other_normals_miss_are_smoothed_with_those_normals(
        models_dir, tmp_path):
    # laid over the flat faces, at 4,000 stitches the model's normals leave 3 to 6 loops missed in every
    # round of local smoothing; the stitch mesh's own normals miss one (a knit of edges 0.94 to 1.58 of
    # the mean), and one round of smoothing around it, with those normals, catches it
    topology = _laid_out(models_dir / "plane_holes.obj", tmp_path, follow_surface=False).stats["topology"]
    assert topology["ok"], topology["attempts"]
    assert topology["layout"].endswith("stitch-mesh normals") and "smoothed locally" in topology["layout"]
    # laid over the model's surface (the default), the stitch mesh's own normals catch every loop at once
    topology = _laid_out(models_dir / "plane_holes.obj", tmp_path).stats["topology"]
    assert topology["ok"], topology["attempts"]


@pytest.mark.models
def test_the_dragon_knits_once_each_place_takes_the_layout_that_catches_its_loops(models_dir, tmp_path):
    # at 4,000 stitches no one layout of the whole dragon catches every loop (the best leaves 5 missed,
    # the model's normals 19), but no stitch is missed by all of them: each place round the stitches that
    # miss takes the normals or local smoothing that catches them there (docs/yarn.md, "The stage")
    topology = _laid_out(models_dir / "dragon.obj", tmp_path).stats["topology"]
    assert topology["ok"], topology["attempts"]
    assert "chosen per region" in topology["layout"]
    per_region = [a for a in topology["attempts"] if "per region" in a["layout"]]
    assert per_region and per_region[0]["regions_changed"] > 0


@pytest.mark.models
def test_the_sword_stops_on_its_thin_blade_without_a_choice_per_region(models_dir, tmp_path):
    # the blade is thinner than the knit: its two sides' yarn passes through each other whatever the
    # layout, so the stage says so at once instead of choosing layouts per place
    topology = _laid_out(models_dir / "sword.obj", tmp_path).stats["topology"]
    assert not topology["ok"] and topology["failure"]["cause"] == "thin"
    assert [a.get("skipped") for a in topology["attempts"] if "per region" in a["layout"]] == [
        "the stitches lie on a part thinner than the knit"]
