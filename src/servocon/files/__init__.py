"""Files servocon writes: result tables (CSV, MAT, netCDF, Parquet), atomic writes, and output paths checked
before any work."""
