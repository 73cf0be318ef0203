"""Testbed: small MDM-style denoisers trained here on real motion capture (procedural motion for quick runs).

``train`` fits them (on action labels; ``--prompts``: on prompts in words, at two model sizes),
``t2m`` the prompt setting's evaluator; ``evaluate`` measures SPG beside the paper's comparison
methods on them (``prompts``: the prompt setting); ``mocap`` reads the Bandai Namco Research motion capture (CC BY-NC 4.0, see NOTICE),
``procedural`` makes download-free motion for quick runs and CI.
"""
