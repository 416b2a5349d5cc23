"""What the hand did: the physical-interaction path and the TSM of the Action Understanding Module (Sec. 3.4.2)."""
