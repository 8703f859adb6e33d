# guojiajeremy/Dinomaly dinomaly_mvtec_uni.py: 10,000 iterations of batch 16 (unified training).
official_budget:
  max_epochs: -1
  max_steps: 10000
