"""Device drivers. Codecs (bytes ↔ messages: NMEA, UBX, SiRF, VISCA, DroneCAN) are pure
modules; the drivers own the ports, timing and recovery (:mod:`.base`), and are found by
config name in :data:`.base.DRIVERS` and built from a robot config by :mod:`.factory`.
``mock/`` holds devices that speak the same protocols on real transports."""
