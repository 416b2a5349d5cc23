"""From action and objects to words: Algorithm 1, the Captioning Scheme, BLEU and the Video2Command baseline."""
