# The paper's st legs.

area:
  origin: {lat: 36.2040, lon: 35.1630, akt_m:s st legs.

are 92.0}
  ch:
  gectiun: land
