"""R2R data: tokenizer and vocabulary, episodes."""
