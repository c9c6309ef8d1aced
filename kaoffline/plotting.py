"""matplotlib for every figure kaoffline draws: PNG files from scripts and commands (Agg), the
inline backend left alone inside a notebook."""


def pyplot():
    import matplotlib

    if matplotlib.get_backend().lower() not in ("agg", "module://matplotlib_inline.backend_inline"):
        matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def file_figure(**kw):
    """A figure only ever saved to a file: `matplotlib.figure.Figure`, never registered with pyplot,
    so nothing to close, and pyplot's import (~0.2 s) stays out of a train run's start-up."""
    from matplotlib.figure import Figure

    return Figure(**kw)
