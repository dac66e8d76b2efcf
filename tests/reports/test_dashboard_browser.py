"""optuna-dashboard, started by ``acpstudy dashboard``, in a real headless browser.

Needs Debian's ``chromium`` and ``chromium-driver`` (``make test`` installs them where it can);
without them the test skips with the reason.
"""

from __future__ import annotations

import os
import shutil
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import optuna
import pytest

from acpstudy.cli import main

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
DRIVER = shutil.which("chromedriver")
pytestmark = [
    pytest.mark.skipif(CHROMIUM is None or DRIVER is None,
                       reason="no headless browser: apt-get install chromium chromium-driver"),
    pytest.mark.slow,  # the four real studies of conftest.py (about 3 minutes here) and a browser
]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _wait_http(url: str, proc: subprocess.Popen[str], timeout: float = 60.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            output = proc.stdout.read() if proc.stdout else ""
            raise AssertionError(f"dashboard exited with {proc.returncode}: {output}")
        try:
            with urllib.request.urlopen(url, timeout=2) as r:
                if r.status == 200:
                    return
        except OSError:
            time.sleep(0.3)
    raise AssertionError(f"no answer from {url} within {timeout} s")


def test_the_dashboard_shows_the_studies_and_a_custom_figure(storage_copy: str, tmp_path: Path,
                                                             capsys: pytest.CaptureFixture[str]) -> None:
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service
    from selenium.webdriver.common.by import By
    from selenium.webdriver.support import expected_conditions as ec
    from selenium.webdriver.support.ui import WebDriverWait

    assert main(["export", "--storage", storage_copy, "--out", str(tmp_path / "r"), "--no-reeval"]) == 0
    capsys.readouterr()
    study_id = optuna.load_study(study_name="ip-acp", storage=storage_copy)._study_id
    port = _free_port()
    proc = subprocess.Popen([sys.executable, "-m", "acpstudy", "dashboard", "--storage", storage_copy,
                             "--port", str(port)], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    options = webdriver.ChromeOptions()
    options.binary_location = str(CHROMIUM)
    for flag in ("--headless=new", "--no-sandbox", "--disable-dev-shm-usage", "--disable-gpu",
                 "--window-size=1400,1000"):
        options.add_argument(flag)
    driver = None
    try:
        _wait_http(f"http://127.0.0.1:{port}/api/studies", proc)
        driver = webdriver.Chrome(service=Service(str(DRIVER)), options=options)
        wait = WebDriverWait(driver, 60)
        driver.get(f"http://127.0.0.1:{port}/dashboard")
        # the study list: every study of the storage, the re-evaluations included
        wait.until(lambda d: "ip-acp" in d.find_element(By.TAG_NAME, "body").text)
        listed = driver.find_element(By.TAG_NAME, "body").text
        assert all(f"ip-{m}" in listed for m in ("np", "ap", "pirl", "acp"))
        # the study page: the learning-curve figure acpstudy export stored, drawn by plotly
        driver.get(f"http://127.0.0.1:{port}/dashboard/studies/{study_id}")
        plot = wait.until(ec.presence_of_element_located(
            (By.CSS_SELECTOR, "[id='user-defined-plot:curves-invertedpendulum'] .main-svg")))
        wait.until(lambda d: "ACP (2 seeds)" in d.find_element(
            By.ID, "user-defined-plot:curves-invertedpendulum").text)
        driver.execute_script("arguments[0].scrollIntoView();", plot)
        shot = tmp_path / "dashboard.png"
        assert driver.save_screenshot(str(shot)) and shot.stat().st_size > 10_000
        if os.environ.get("ACPSTUDY_SCREENSHOT_DIR"):
            shutil.copy(shot, Path(os.environ["ACPSTUDY_SCREENSHOT_DIR"]) / "dashboard.png")
    finally:
        if driver is not None:
            driver.quit()
        proc.terminate()
        proc.wait(timeout=30)
