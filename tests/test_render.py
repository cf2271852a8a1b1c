"""Renders are real images of the expected size; a moving episode's frames differ; reports."""

from __future__ import annotations

import warnings

import numpy as np
import optuna
import pytest
import torch
from PIL import Image

from policies import checkpoint
from policies.trpo import TRPO
from roach_design.core.design import Design
from roach_design.core.errors import OptionError
from roach_design.sim.env import ACT_DIM, OBS_DIM, EnvConfig
from roach_design.sim.scripted import ScriptedClimber


@pytest.fixture(scope="module")
def gl():
    try:
        import mujoco

        from mjcf_builder.scene import compile_model

        r = mujoco.Renderer(compile_model(Design()), 32, 32)
        r.close()
    except Exception as exc:  # no EGL/OSMesa on this machine
        pytest.skip(f"no offscreen OpenGL (MUJOCO_GL=egl or osmesa): {exc}")


def test_design_still_and_episode_frames(gl, tmp_path) -> None:
    from roach_design.evaluation.render import render_design_png, render_episode

    png = render_design_png(Design(), tmp_path / "d.png")
    img = np.asarray(Image.open(png))
    assert img.shape == (360, 640, 3) and img.std() > 10
    res = render_episode(Design(), ScriptedClimber(), EnvConfig(start="II", horizon_actions=20), 0,
                         tmp_path / "e.gif", 320, 180, max_frames=12)
    gif = Image.open(tmp_path / "e.gif")
    assert res["frames"] == 12 and gif.n_frames == 12 and gif.size == (320, 180)
    gif.seek(1)
    first = np.asarray(gif.convert("RGB")).astype(int)
    gif.seek(11)
    last = np.asarray(gif.convert("RGB")).astype(int)
    assert np.abs(first - last).mean() > 1.0  # the robots moved
    render_episode(Design(), ScriptedClimber(), EnvConfig(start="III", horizon_actions=5), 0, tmp_path / "e.mp4",
                   320, 176)
    import imageio_ffmpeg

    reader = imageio_ffmpeg.read_frames(str(tmp_path / "e.mp4"))
    meta = next(reader)
    frames = list(reader)
    assert tuple(meta["size"]) == (320, 176) and len(frames) >= 2 and len(frames[0]) == 320 * 176 * 3
    with pytest.raises(OptionError, match="--out"):
        render_episode(Design(), ScriptedClimber(), EnvConfig(), 0, tmp_path / "e.avi")


def test_study_report_holds_every_promised_file(gl, tmp_path, monkeypatch) -> None:
    from search import study as studies
    from search.report import report

    monkeypatch.setenv(studies.RUNS_ENV, str(tmp_path / "runs"))
    torch.manual_seed(0)
    checkpoint.save(TRPO(OBS_DIM, ACT_DIM), tmp_path / "base")
    spec = tmp_path / "spec.toml"
    spec.write_text(f"""
[study]
base_policy = "{tmp_path / 'base'}"
[task]
scenario = "III"
horizon_s = 1.0
[budget]
finetune_iterations = 0
eval_episodes = 2
[sampler]
kind = "random"
[objectives]
secondary = "total_magnet_mass_kg"
[space]
"magnets.cover_m" = {{ low = 0.0005, high = 0.003 }}
"tether.max_tension_n" = {{ low = 0.1, high = 1.5 }}
[confirm]
top_k = 1
episodes = 2
""")
    studies.create("rep", spec)
    with warnings.catch_warnings(record=True) as seen:  # before any trial: a report that says so, no empty plots
        warnings.simplefilter("always")
        early = report("rep", tmp_path / "early")
    assert sorted(early) == ["index"] and "No completed trial yet" in early["index"].read_text()
    assert "No plots" in early["index"].read_text() and not [w for w in seen if "artists" in str(w.message)]
    st = studies.run("rep", 3, sampling_workers=0)
    studies.confirm("rep", sampling_workers=0)
    assert all(t.state == optuna.trial.TrialState.COMPLETE for t in st.trials)
    for t in st.trials:  # every finished trial carries a picture of its design
        assert (studies.run_dir("rep") / "trials" / f"{t.number:06d}" / "design.png").exists()
    files = report("rep", tmp_path / "report")
    for key in ("index", "history_png", "history_html", "slice_png", "slice_html", "pareto_png", "pareto_html",
                "success_vs_params_png", "best_design.png"):
        assert key in files and files[key].exists() and files[key].stat().st_size > 500, key
    index = files["index"].read_text()
    assert "Best confirmed design" in index and "minus baseline, paired" in index and "Pareto front" in index
    assert "pareto.png" in index and "success_vs_params.png" in index
    assert "confirmed zero-shot" in index  # its [budget] fine-tunes 0 iterations, and says so
    assert index.index("Result (confirmed") < index.index("pareto.png")  # the result comes first
    assert "over its task: the `III` start, episodes of up to 1 s, in one arena: step:0.05 in 0.2 m" in index
    machines = "- Machines the trials ran on (the trials' Parquet rows, `machine_*` columns):\n"
    assert f"{machines}  - {len(st.trials)} trials on" in index  # which machine class made these numbers


def test_the_slice_picture_puts_at_most_three_parameters_a_row(tmp_path) -> None:
    """Optuna draws one row: ten searched fields gave panels too narrow for their labels."""
    import matplotlib.pyplot as plt

    from search.report import _slice_png

    def picture(n: int):
        study = optuna.create_study(direction="maximize", sampler=optuna.samplers.RandomSampler(0))
        study.optimize(lambda t: sum(t.suggest_float(f"field_{i}_m", 0, 1) for i in range(n)) / n, n_trials=6)
        return plt.imread(_slice_png(study, tmp_path / f"slice{n}.png", target_name="success rate")).shape

    (h3, w3, _), (h7, w7, _) = picture(3), picture(7)
    assert 2.7 < h7 / h3 < 3.1 and w7 < 1.05 * w3  # 3 + 2 + 2: three rows, none wider than a row of three
