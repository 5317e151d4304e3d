"""The onboard runtime: state estimation now; the supervisor, navigator, capture and GCS
link as they land. Logic here is plain classes; processes wire them to I/O."""
