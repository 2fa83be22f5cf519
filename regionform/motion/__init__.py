"""How the region moves: reference paths x_o(t) with x_o' and x_o'' (eqs. 14-15), rotating and
scaling regions, and the frame sources (static, moving, host-driven).
"""
