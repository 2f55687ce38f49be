# @package _global_
# Jang's normalised step with the step-size rule instead of Adam.
model:
  optimizer: jang
  lr: 0.01
  scaled: true
