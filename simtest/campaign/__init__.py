"""Scenario campaigns: many sequences from a few base scenes, generated on Ray.

``load_campaign(path)`` reads and expands a campaign file (:mod:`simtest.campaign.spec`);
``run_campaign(campaign, out)`` generates its stores and ``out/index.json``
(:mod:`simtest.campaign.runner`, which imports Ray only when it runs);
``simtest.campaign.index.stores(index, split)`` reads the index back as store directories.
"""

from simtest.campaign.spec import Campaign, SequenceSpec, load_campaign

__all__ = ["Campaign", "SequenceSpec", "load_campaign", "run_campaign"]


def run_campaign(*args, **kwargs):
    """See :func:`simtest.campaign.runner.run_campaign`."""
    from simtest.campaign.runner import run_campaign as run

    return run(*args, **kwargs)
