"""View planning (paper, section II): ray casting, the goodness of a view, coverage buckets,
GOODNESSGREEDY with its roadmap tour, the online particle planner, and the plan's exports
and figures. It stands on :mod:`facadebot.world`.

A pure library: no asyncio, no clocks, no zenoh.
"""
