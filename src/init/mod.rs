//! Initializers: how the first model's data is gathered. (being written)
