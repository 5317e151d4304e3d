"""Mock devices that speak the real protocols on the other end of a real transport."""
