import cProfile, pstats, sys
sys.path.insert(0,".")
from bench.bench_focus import paper_standin, paper_camera
from cinelens.focus import FocusProcessor
s = paper_standin(512); cam = paper_camera(512)
r = FocusProcessor(mode="paper", threads=1, depth_attenuation=True)(s, cam)
fp = FocusProcessor(mode="layered", threads=1, bank=r.bank, depth_attenuation=True); fp(s,cam)
cProfile.run("fp(s,cam)", "/tmp/pl.out")
pstats.Stats("/tmp/pl.out").sort_stats("cumulative").print_stats(25)
