"""Progress bars of the long commands: one bar per stage, each with its true total.

A command whose later stages depend on earlier results (the Ka grid's size is the length of the
shortlist the search leaves) cannot know one total at the start; each stage's bar is made when
its size is known, numbered ``k/n`` so the user sees how far the run is.
"""
from __future__ import annotations


def stage_bar(command: str, index: int, count: int, name: str, total: int, disable: bool = False):
    """The bar of stage ``index`` of ``count`` of ``command``.

    Parameters
    ----------
    command : str
        ``"tune"``, ``"tune kalman"``...
    index, count : int
        Stage number (from 1) and number of stages.
    name : str
        What the stage does.
    total : int
        Its units of work (evaluations, gradient steps, grid points).
    disable : bool
        No bar (``--quiet``).

    Returns
    -------
    tqdm.tqdm
    """
    from tqdm import tqdm

    return tqdm(total=total, desc=f"{command} {index}/{count}: {name}", disable=disable)
