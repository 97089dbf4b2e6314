"""Small helpers every floor may use (the bottom floor, beside `errors` and `fileio`): keeping
credentials out of what we write (`secrets`), matplotlib as our figures use it (`figures`) and
torch dtypes by our short names (`dtypes`)."""
