"""`trajpred replay`: a recording replayed through a running service, watched live in a browser.

A client of the service like any other: it reads a recording through training.data's readers,
sends its frames to `WS /v1/stream` as a sensor would, scores the answers against what the
recording says happened, and serves a plain HTML/JS page (replay/static/) that draws it all. It
imports training.data, training.metrics / baselines (numpy only) and app.core, never torch and
never the service's code.

    recording.py  the recording as frames: who is where at each 0.1 s step, histories, truth
    score.py      running RMSE at 1-5 s and lane changes recognised before the crossing
    player.py     the sensor: frames out on a clock the page controls, answers in
    page.py       the local web server: the page's files, its WebSocket, /stats
    session.py    wires the three together and reports at the end
    cli.py        the subcommand's options
    chromium.py   headless Chromium over the DevTools protocol (tests and the benchmark)
    synthetic.py  a small kinematic traffic scene in the NGSIM format (tests and the benchmark)
    bench.py      `python -m replay.bench`: does a 200-vehicle replay keep up in real time?
"""
