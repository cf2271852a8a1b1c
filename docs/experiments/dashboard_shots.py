"""The README's two optuna-dashboard screenshots, taken from a study in a real browser.

python docs/experiments/dashboard_shots.py magnets-and-tether
starts `roach-design study dashboard NAME` on a free port and saves the study's page
(history, importances) as docs/dashboard.png and its trials page (each trial's note and
artifacts) as docs/dashboard-trial.png. Needs Debian's chromium and chromium-driver and
selenium (the dev extra), as tests/test_dashboard.py does.
"""

import shutil
import socket
import subprocess
import sys
import time

from selenium import webdriver
from selenium.webdriver.chrome.service import Service

from search import study as studies


def main(name: str) -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    study_id = studies.load(name)[0]._study_id
    server = subprocess.Popen([sys.executable, "-m", "roach_design.cli", "study", "dashboard", name,
                               "--port", str(port)])
    opts = webdriver.ChromeOptions()
    opts.binary_location = shutil.which("chromium")
    for flag in ("--headless=new", "--no-sandbox", "--disable-gpu", "--window-size=1400,860"):
        opts.add_argument(flag)
    driver = None
    try:
        deadline = time.time() + 60  # the server loads the study's trials before it listens
        while time.time() < deadline:
            with socket.socket() as s:
                if s.connect_ex(("127.0.0.1", port)) == 0:
                    break
            time.sleep(0.3)
        driver = webdriver.Chrome(service=Service(shutil.which("chromedriver")), options=opts)
        for page, out in (("", "docs/dashboard.png"), ("/trials", "docs/dashboard-trial.png")):
            driver.get(f"http://127.0.0.1:{port}/dashboard/studies/{study_id}{page}")
            time.sleep(10)  # plotly draws after the data arrives
            driver.save_screenshot(out)
            print(out)
    finally:
        if driver is not None:
            driver.quit()
        server.terminate()
        server.wait(timeout=30)


if __name__ == "__main__":
    main(sys.argv[1])
