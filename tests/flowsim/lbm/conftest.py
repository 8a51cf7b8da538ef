import os

# Two cores shared with others: keep the generated kernels' OpenMP polite.
os.environ.setdefault("OMP_NUM_THREADS", "2")
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
