"""Evaluation: pose errors (ADD, ADI, MSSD, MSPD, VSD), detection IoU, BOP results, reports."""
