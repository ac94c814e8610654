"""Developer and research tools: ``harness bench`` (``bench``, ``bench_markdown``,
``estimation_bench``) and the obstacle-placement search (``placement``). The runtime
(run, loop, drivers, control, perception) never imports this package; the CLI imports
a tool only when its command runs."""
