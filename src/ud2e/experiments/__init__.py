"""Experiments that combine the flows: Table 1's ablation (`ablation`: train every variant, then evaluate it).

The only package besides `ud2e.cli` that imports two flows (train and evaluate).
"""
