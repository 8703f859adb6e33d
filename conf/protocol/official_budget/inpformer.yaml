# luow23/INP-Former INP_Former_Multi_Class.py (unified training): 10,000 iterations of batch 16, as Dinomaly's.
official_budget:
  max_epochs: -1
  max_steps: 10000
