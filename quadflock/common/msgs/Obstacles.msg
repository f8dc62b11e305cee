# simhost -> agents, on change: perceived obstacles (true centre + seeded uncertainty).
float64 sim_time
float64[] x
float64[] y
float64[] radius
float64 uncertainty_m
