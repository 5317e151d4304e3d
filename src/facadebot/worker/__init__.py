"""The offboard mosaic worker: the capture subscriber, the durable frame store (files +
SQLite), a mosaic job per completed pass, status queries, sharding, and the zenoh router
that lets several workers and robots meet (README "Capture stream and worker")."""
