"""The README's curl tour, taken from the README text itself and run in bash against the
service started by ``scripts/serve`` (the README's first command): the README cannot drift
from the product without this test failing.

The only rewrites: the port (a free one instead of 8000), ``PLAN=p-…`` / ``JOB=j-…`` /
``RECIPE=r-…`` take the id from the previous answer, and the event stream ends after a few seconds instead of Ctrl-C.
"""
from __future__ import annotations

import json
import re
import subprocess

from .conftest import ROOT, clean_env

PRELUDE = r'''
set -u
curl() {
    local extra=()
    case " $* " in *" -sN "*) extra=(--max-time 4) ;; esac
    command curl "${extra[@]}" "$@" | tee "$TOUR_LAST"
    local rc=${PIPESTATUS[0]}
    [ "$rc" = 28 ] && rc=0   # the event stream, ended by --max-time instead of Ctrl-C
    echo
    return "$rc"
}
last_id() { grep -o "\"id\": *\"$1-[^\"]*\"" "$TOUR_LAST" | head -n 1 | grep -o "$1-[^\"]*"; }
'''


def readme_tour() -> list[str]:
    text = (ROOT / "README.md").read_text()
    section = text.split("## Quick tour (curl)", 1)[1]
    block = re.search(r"```sh\n(.*?)```", section, re.S)
    assert block, "README: no ```sh block under 'Quick tour (curl)'"
    return block.group(1).splitlines()


def to_script(lines: list[str], port: int) -> tuple[str, list[str]]:
    """The tour as one bash script that prints ``@@ <n>`` before the n-th command."""
    out, commands, heredoc = [PRELUDE], [], None
    for line in lines:
        line = line.replace("http://127.0.0.1:8000", f"http://127.0.0.1:{port}")
        if heredoc is not None:
            out.append(line)
            if line.strip() == heredoc:
                heredoc = None
            continue
        if not line.strip():
            continue
        m = re.fullmatch(r"(PLAN|JOB|RECIPE)=([pjr])-…\s*(#.*)?", line.strip())
        if m:
            line = f"{m.group(1)}=$(last_id {m.group(2)})"
        out.append(f"echo '@@ {len(commands)}'")
        commands.append(line)
        out.append(line)
        h = re.search(r"<<'?(\w+)'?", line)
        if h:
            heredoc = h.group(1)
    return "\n".join(out) + "\n", commands


def outputs(stdout: str, commands: list[str]) -> dict[str, str]:
    """Each command's text → what it printed."""
    parts = re.split(r"^@@ (\d+)$", stdout, flags=re.M)
    return {commands[int(n)]: text.strip("\n") for n, text in zip(parts[1::2], parts[2::2])}


def answer(out: dict[str, str], starts: str) -> str:
    found = [v for k, v in out.items() if k.startswith(starts)]
    assert found, f"no tour command starts with {starts!r}: {list(out)}"
    return found[0]


def test_readme_curl_tour_runs_as_written(serve, tmp_path):
    data = tmp_path / "data"
    svc = serve(use_scripts_serve=True, env=clean_env(MOLDCLEAN_DATA_DIR=str(data)))
    assert (data / "operator.token").is_file()
    script, commands = to_script(readme_tour(), svc.port)
    proc = subprocess.run(["bash", "-c", script], cwd=tmp_path, capture_output=True, text=True,
                          timeout=600, stdin=subprocess.DEVNULL,
                          env=clean_env(TOUR_LAST=str(tmp_path / "last.out")))
    assert proc.returncode == 0, f"{proc.stdout}\n{proc.stderr}\n{svc.output()}"
    out = outputs(proc.stdout, commands)
    created = json.loads(answer(out, "curl -s -H \"$H\" -H 'content-type: application/json' "
                                     "-d @req.json").strip())
    assert created["id"].startswith("p-") and created["summary"]["n_layers"] >= 1
    assert (tmp_path / "preview.svg").read_text().lstrip().startswith(("<svg", "<?xml"))
    csv_head = answer(out, "curl -s -H \"$H\" \"$API/plans/$PLAN/trajectory").splitlines()
    assert csv_head[0] == ("cycle,t_s,phase,layer,x_mm,y_mm,z_mm,c_deg,x_pulses,y_pulses,"
                           "z_pulses,c_pulses")
    assert "drives" in json.loads(answer(out, "curl -s -H \"$H\" -X POST $API/drives/home"))
    job = json.loads(answer(out, "curl -s -H \"$H\" -H 'content-type: application/json' -d \"{"))
    assert job["id"].startswith("j-"), job
    assert "event: state" in answer(out, "curl -sN")
    held = json.loads(answer(out, "curl -s -H \"$H\" -X POST $API/jobs/$JOB/hold"))
    assert held["state"] in ("holding", "held"), held
    resumed = json.loads(answer(out, "curl -s -H \"$H\" -X POST $API/jobs/$JOB/resume"))
    assert resumed["state"] == "running", resumed
    slower = json.loads(answer(out, "curl -s -H \"$H\" -H 'content-type: application/json' "
                                    "-d '{\"percent\": 50}'"))
    assert slower["override"]["percent"] == 50, slower
    last = json.loads(answer(out, "curl -s -H \"$H\" $API/jobs/$JOB ").strip())
    assert last["state"] in ("running", "completed") and last["id"] == job["id"]
    assert last["percent"] > 0
    recipes = json.loads(answer(out, "curl -s -H \"$H\" $API/recipes "))["items"]
    assert len(recipes) == 3 and recipes[0]["id"].startswith("r-")
    from_recipe = json.loads(answer(out, "curl -s -H \"$H\" -X POST $API/recipes/$RECIPE/plan"))
    assert from_recipe["id"].startswith("p-") and from_recipe["recipe"] == {
        "id": recipes[0]["id"], "name": recipes[0]["name"], "version": 1}
    jog = json.loads(answer(out, "curl -s -H \"$H\" $API/jog "))
    assert [a["axis"] for a in jog["axes"]] == ["x", "y", "z", "c"] and jog["lease_ms"] <= 250
