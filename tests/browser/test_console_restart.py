"""The console recovers after the service restarts: the page shows the lost connection while the
service is down, reconnects by itself, keeps its session (no new sign-in), shows the job the
restart interrupted with the steps a resume needs, and the resume works from the page."""
from __future__ import annotations

import pytest

from tests.api.support import OPERATOR

from .harness import readme_job

pytestmark = pytest.mark.browser



def test_the_page_recovers_after_the_service_restarts(own_serve, browser_factory):
    api = f"{own_serve.url}/api/v1"
    readme_job(api)

    page = browser_factory().open(own_serve.url + "/")
    page.sign_in(OPERATOR)
    page.click('nav button[data-screen="job"]')
    page.wait_for(lambda: page.job_state() == "running", "the running job on screen")
    page.wait_for(lambda: page.js("return window.__console.stats.progress") >= 5, "live progress")
    page.shot("before-restart")

    assert own_serve.stop() == 0, own_serve.log()  # SIGTERM: the job stops as interrupted
    page.wait_for(lambda: "abnormal" in page.el("#conn").get_attribute("class"),
                  "the lost connection shown")
    assert page.text("#conn") == "No connection to the service"
    page.shot("service-down")

    own_serve.start()  # same port, same data directory
    page.wait_for(lambda: page.text("#conn") == "Connected", "the connection back")
    page.wait_for(lambda: page.job_state() == "interrupted", "the interrupted job")
    assert not page.visible("#signin")  # the session survived the restart
    page.wait_for(lambda: page.visible("#job-steps"), "the resume steps")
    assert "home" in page.text("#job-steps") and "resume" in page.text("#job-steps")
    page.shot("after-restart")

    page.click("#job-home")  # the restarted embedded simulator is not referenced
    page.wait_for(lambda: page.el("#job-drives").get_attribute("data-referenced") == "all",
                  "every axis referenced again")
    page.click("#job-resume")
    page.wait_for(lambda: page.job_state() == "running", "the resumed job running")
    page.shot("resumed")
    assert page.errors() == [] or all("Failed to load resource" in e or "ERR_CONNECTION" in e
                                      for e in page.errors())
