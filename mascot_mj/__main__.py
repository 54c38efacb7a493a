from mascot_mj.cli import program

program()
