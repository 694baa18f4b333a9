"""Joint RL of the discriminator (TC-GRPO) and the generator (on-policy generator
optimisation) in BEV-Warp (paper Sec. 3.3). Pure pieces — advantages, the clipped
objective, the adaptive entropy coefficient, the FIFO buffer, the OGO retiming — live in
their own modules and are tested alone; :mod:`rad2cli.rl.train` is the recipe that drives
them."""
