import sys; sys.path.insert(0, __import__("os").path.dirname(__import__("os").path.abspath(__file__)))
from functools import partial
from harness import run_setting
from variants import short_merge, short_zipper
out = "merge_study_results.jsonl"
run_setting("merge, taper 10 m, stop line 8", partial(short_merge, taper_m=10.0), out=out)
run_setting("zipper, taper 10 m, stop line 8", partial(short_zipper, taper_m=10.0), out=out)
run_setting("merge, taper 15 m, stop line 8", partial(short_merge, taper_m=15.0), out=out)
