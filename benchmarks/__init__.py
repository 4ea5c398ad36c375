"""`trajpred bench`: the service and a naive baseline under the same load, on 2 pinned cores.

server.py starts and measures the server processes, naive_app.py is the baseline, load.py is the
load generator (its own processes: wrk or httpx for REST, websockets for streams), cli.py runs
every scenario against both servers and writes benchmarks/RESULTS.md.
"""
