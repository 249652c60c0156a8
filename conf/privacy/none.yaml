# No differential privacy (epsilon = infinity).
mode: none
