"""GTSAM factor-graph smoother: rotating-Earth preintegration in ECEF
(:mod:`.preintegration`), measurement factors (:mod:`.factors`), the graph builder
(:mod:`.builder`) and the isam2 / fixed-lag / batch modes (:mod:`.modes`)."""
