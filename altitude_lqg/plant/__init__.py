"""The vehicle and its air: the paper's plant model, gusts and turbulence, the sensor models and converters."""
