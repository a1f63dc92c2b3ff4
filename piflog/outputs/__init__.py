"""Files made from results: the analysis folder (summary.json, parquet tables, analysis.rrd,
PNG maps). Above :mod:`piflog.viz` in the layers: it may draw (Rerun, OpenCV); the analysis
and learning packages below it only compute."""
