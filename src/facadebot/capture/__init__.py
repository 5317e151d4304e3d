"""The capture stream: the zenoh sessions that carry it (and, with the capture-stream work,
the capture message, the key table, the onboard spool and the publisher)."""
