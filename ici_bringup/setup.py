from setuptools import find_packages, setup

PACKAGE = 'ici_bringup'

setup(
    name=PACKAGE,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', [f'resource/{PACKAGE}']),
        (f'share/{PACKAGE}', ['package.xml']),
        (f'share/{PACKAGE}/config', ['config/ici.yaml', 'config/ici.rviz']),
        (f'share/{PACKAGE}/launch', ['launch/ici.launch.py']),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='ici maintainers',
    maintainer_email='maintainers@ici.invalid',
    description='Runs ici_localizer and ici_selfcalib together.',
    license='Apache-2.0',
    python_requires='>=3.11',
    entry_points={'console_scripts': ['ici-bringup = ici_bringup.bringup:main']},
)
