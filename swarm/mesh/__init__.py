"""The Zenoh mesh: key expressions, versioned messages, the Zenoh adapter."""
