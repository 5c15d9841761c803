area:
  origin: {lat: 36.2, lon: 36.1, "alt\nm": 90}
