"""Gains files tuned by `ukjax tune` under hardware limits, shipped with ukjax for `ukjax reproduce`
("On hardware limits"). COMMANDS.md beside them says which command made each one."""
