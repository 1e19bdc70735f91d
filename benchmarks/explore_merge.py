"""Issue 34's numbers: explore.html's size and load time, and a merge's cost against one run.

    python benchmarks/explore_merge.py [--spec grid4d] [--T SECONDS] [--shards 4] [--work DIR] [--json PATH]

Runs `ukjax sweep SPEC` once, then the same sweep as N `--shard I/N` runs and `ukjax merge`,
each a fresh process timed from outside (wall, start-up and compile included); checks that the
merged files are the same bytes as the one run's; then opens the one run's explore.html in
headless Chromium (playwright with the system chromium, network blocked) three times and times
the load up to the page's first drawn heatmap (window.ukjaxExplorer.ready). --T shortens the
horizon (the spec copied with its [sweep] T replaced): the page and the merge's work do not
depend on T, the rollouts do.
"""
import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import time

SAME = ("results.npz", "results.csv", "results.nc", "explore.html")


def _timed(cmd):
    t = time.perf_counter()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
    return time.perf_counter() - t


def page_load(path, repeat=3):
    from playwright.sync_api import sync_playwright
    exe = os.environ.get("UKJAX_CHROMIUM") or shutil.which("chromium")
    out = []
    with sync_playwright() as pw:
        b = pw.chromium.launch(executable_path=exe, args=["--no-sandbox", "--enable-unsafe-swiftshader",
                                                          "--use-angle=swiftshader"])
        try:
            for _ in range(repeat):
                ctx = b.new_context(offline=True)
                ctx.route("**/*", lambda r: r.continue_() if r.request.url.startswith("file://") else r.abort())
                page = ctx.new_page()
                t = time.perf_counter()
                page.goto("file://" + os.path.abspath(path))
                page.wait_for_function("window.ukjaxExplorer && window.ukjaxExplorer.ready", timeout=120000)
                out.append(time.perf_counter() - t)
                ctx.close()
        finally:
            b.close()
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--spec", default="grid4d")
    ap.add_argument("--T", type=float, default=None)
    ap.add_argument("--shards", type=int, default=4)
    ap.add_argument("--work", default="explore_merge_work")
    ap.add_argument("--json", default=None)
    a = ap.parse_args()
    from ukjax.app import sweep as app_sweep
    os.makedirs(a.work, exist_ok=True)
    spec = os.path.join(a.work, "spec.toml")
    text = app_sweep.read_spec_text(a.spec)
    if a.T is not None:
        text = re.sub(r"(?m)^T\s*=.*$", f"T = {a.T!r}", text, count=1)
    with open(spec, "w", encoding="utf-8") as f:
        f.write(text)
    ukjax = [sys.executable, "-m", "ukjax.cli"]
    d = lambda name: os.path.join(a.work, name)  # noqa: E731
    for name in ["full", "merged"] + [f"shard{i}" for i in range(1, a.shards + 1)]:
        shutil.rmtree(d(name), ignore_errors=True)
    res = {"spec": a.spec, "T": a.T, "shards": a.shards}
    res["one_run_s"] = _timed(ukjax + ["sweep", spec, "--out", d("full"), "--no-progress"])
    res["shard_s"] = [_timed(ukjax + ["sweep", spec, "--out", d(f"shard{i}"), "--shard", f"{i}/{a.shards}",
                                      "--no-progress"]) for i in range(1, a.shards + 1)]
    res["merge_s"] = _timed(ukjax + ["merge"] + [d(f"shard{i}") for i in range(1, a.shards + 1)]
                            + ["--out", d("merged")])
    res["merge_over_one_run"] = res["merge_s"] / res["one_run_s"]
    res["same_bytes"] = {n: open(os.path.join(d("full"), n), "rb").read() == open(os.path.join(d("merged"), n), "rb").read()
                         for n in SAME}
    page = os.path.join(d("full"), "explore.html")
    res["explore_html_bytes"] = os.path.getsize(page)
    res["explore_load_s"] = page_load(page)
    print(json.dumps(res, indent=2))
    if a.json:
        with open(a.json, "w", encoding="utf-8") as f:
            json.dump(res, f, indent=2)


if __name__ == "__main__":
    main()
