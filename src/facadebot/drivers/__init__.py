"""Device protocols. Codecs (bytes ↔ messages) are pure modules; the drivers that own ports,
timing and recovery land with the drivers issue and use them."""
