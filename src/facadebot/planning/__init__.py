"""View planning: the building world, and (as they land) ray casting, goodness and tours.

A pure library: no asyncio, no clocks, no zenoh.
"""
