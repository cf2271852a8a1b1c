"""optuna-dashboard in a real browser: trials, values, notes and artifacts appear on the page.

Skipped only where no Chromium is installed (.ci/run installs Debian's chromium and
chromium-driver). Set ROACH_DESIGN_SCREENSHOT=path.png to keep the trials page.
"""

from __future__ import annotations

import os
import shutil
import socket
import subprocess
import sys
import time

import pytest
import torch

from policies import checkpoint
from policies.trpo import TRPO
from roach_design.sim.env import ACT_DIM, OBS_DIM
from search import study as studies

CHROMIUM, DRIVER = shutil.which("chromium"), shutil.which("chromedriver")
pytestmark = pytest.mark.skipif(not (CHROMIUM and DRIVER), reason="no chromium / chromedriver installed")

SPEC = """
[study]
base_policy = "{base}"
seed = 2
[task]
scenario = "II"
horizon_s = 2.0
[budget]
finetune_iterations = 1
finetune_batch_actions = 60
eval_episodes = 3
[sampler]
kind = "random"
[pruner]
kind = "none"
[space]
"magnets.cover_m" = {{ low = 0.0005, high = 0.003 }}
"""


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _browser():
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    opts = webdriver.ChromeOptions()
    opts.binary_location = CHROMIUM
    for flag in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync",
                 "--disable-dev-shm-usage", "--window-size=1400,1000"):
        opts.add_argument(flag)
    return webdriver.Chrome(service=Service(DRIVER), options=opts)


def _wait_for_text(driver, needles: list[str], timeout: float = 60.0) -> str:
    deadline, text = time.time() + timeout, ""
    while time.time() < deadline:
        text = driver.find_element("tag name", "body").text
        if all(n in text for n in needles):
            return text
        time.sleep(0.5)
    raise AssertionError(f"{needles} not on the page; it shows:\n{text[-3000:]}")


def test_the_dashboard_shows_trials_values_notes_and_artifacts(tmp_path, monkeypatch) -> None:
    monkeypatch.setenv(studies.RUNS_ENV, str(tmp_path / "runs"))
    torch.manual_seed(0)
    checkpoint.save(TRPO(OBS_DIM, ACT_DIM), tmp_path / "base")
    spec = tmp_path / "spec.toml"
    spec.write_text(SPEC.format(base=tmp_path / "base"))
    studies.create("dash", spec)
    st = studies.run("dash", 2, sampling_workers=0)
    port = _free_port()
    server = subprocess.Popen([sys.executable, "-m", "roach_design.cli", "study", "dashboard", "dash", "--port",
                               str(port)], env={**os.environ}, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    driver = None
    try:
        deadline = time.time() + 60
        while time.time() < deadline:
            with socket.socket() as s:
                if s.connect_ex(("127.0.0.1", port)) == 0:
                    break
            time.sleep(0.3)
        driver = _browser()
        study_id = st._study_id
        driver.get(f"http://127.0.0.1:{port}/dashboard/studies/{study_id}")
        _wait_for_text(driver, ["success_rate"])  # the objective's name, not "Objective 0"
        driver.get(f"http://127.0.0.1:{port}/dashboard/studies/{study_id}/trials")
        best = max(st.trials, key=lambda t: t.values[0] if t.values else -1)
        text = _wait_for_text(driver, ["Trial 0", "Trial 1", "Wilson interval", "scene.xml"])
        assert f"{best.values[0]:.1%}" in text or f"{best.values[0]}" in text
        shot = os.environ.get("ROACH_DESIGN_SCREENSHOT") or str(tmp_path / "dashboard.png")
        driver.save_screenshot(shot)
        assert os.path.getsize(shot) > 10_000
    finally:
        if driver is not None:
            driver.quit()
        server.terminate()
        server.wait(timeout=30)
