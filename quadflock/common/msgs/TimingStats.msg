# Running timing statistics of one loop (ms).
uint64 count
float64 median
float64 p95
float64 p99
float64 max
