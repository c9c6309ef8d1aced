"""matplotlib for every figure kaoffline draws: PNG files from scripts and commands (Agg), the
inline backend left alone inside a notebook."""


def pyplot():
    import matplotlib

    if matplotlib.get_backend().lower() not in ("agg", "module://matplotlib_inline.backend_inline"):
        matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt
