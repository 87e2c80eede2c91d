"""Model code shared by drivers, twins and widgets: orientation maths and the transmitter's channel map."""
