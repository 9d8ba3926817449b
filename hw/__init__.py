"""Hardware abstraction: thin lifecycle-checked interfaces and the backends behind them."""
