"""Campaigns: one disturbed run (:class:`Scenario`), Monte Carlo and sweeps on local processes or Dask.

``python -m kbctrl.campaign --spec SPEC`` (:mod:`kbctrl.campaign.cli`).
"""
from kbctrl.campaign.runner import CampaignSpec, load_spec, run_campaign, spec_from_dict, summarise
from kbctrl.campaign.scenario import Scenario, run_scenario, setup_run

__all__ = ["CampaignSpec", "load_spec", "run_campaign", "spec_from_dict", "summarise", "Scenario", "run_scenario",
           "setup_run"]
